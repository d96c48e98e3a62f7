"""Writing depth recordings in every layout depthkit ingests (for the demo, benchmarks, tests).

`write_recording` writes known depth (and optionally colour) frames as a librealsense
recorder bag or a realsense-ros driver bag, into a ROS1 ``.bag``, a ROS2 folder (sqlite3
or mcap storage) or a ROS1-profile ``.mcap`` file, with raw or compressedDepth transport or
as organised point clouds; with colour calibration, the depth-to-colour extrinsics are
written as the recorder writes them (``.../tf/0``) or as the driver does (``/tf_static``).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from depthkit.samples import ros_messages as enc
from depthkit.samples.frames import synthetic_frames
from depthkit.vehicle.camera import HFOV_DEG

__all__ = ["Layout", "Storage", "Transport", "write_demo_recording", "write_recording"]

Layout = Literal["realsense", "driver"]
Storage = Literal["ros1", "sqlite3", "mcap", "mcap-ros1"]
Transport = Literal["raw", "png", "rvl", "points"]
Compression = Literal["none", "bz2", "lz4"]
_IMAGE, _COMPRESSED = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"
_CLOUD, _TRANSFORM, _TF = "sensor_msgs/msg/PointCloud2", "geometry_msgs/msg/Transform", "tf2_msgs/msg/TFMessage"
# camera_link <- camera_*_frame (x forward) <- camera_*_optical_frame (z forward), as realsense-ros has them
_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
_INFO, _F32, _STREAM = "sensor_msgs/msg/CameraInfo", "std_msgs/msg/Float32", "realsense_msgs/msg/StreamInfo"


class _Sink:
    """One writer interface over rosbags' ROS1/ROS2 writers and the mcap library's writer."""

    def __init__(self, path: Path, storage: Storage, compression: Compression = "none", chunk_bytes: int = 0) -> None:
        self.storage = storage
        self.version: enc.RosVersion = 2 if storage in ("sqlite3", "mcap") else 1
        self.ts = enc.typestore_for(self.version)
        self.conns: dict[str, Any] = {}
        if storage == "ros1":
            from rosbags.rosbag1 import Writer as Writer1

            self.w: Any = Writer1(path)
            if compression != "none":
                self.w.set_compression(Writer1.CompressionFormat[compression.upper()])
            if chunk_bytes:
                self.w.chunk_threshold = chunk_bytes
            self.w.open()
        elif storage in ("sqlite3", "mcap"):
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Writer2

            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer2(path, version=9, storage_plugin=plugin)
            self.w.open()
        else:
            from mcap.writer import Writer as McapWriter

            self._file = open(path, "wb")  # noqa: SIM115 (closed in close())
            self.w = McapWriter(self._file, chunk_size=chunk_bytes or 1 << 20)
            self.w.start(profile="ros1", library="depthkit")
            self.schemas: dict[str, int] = {}

    def _conn(self, topic: str, msgtype: str) -> Any:
        if topic in self.conns:
            return self.conns[topic]
        if self.storage == "mcap-ros1":
            if msgtype not in self.schemas:
                msgdef, _ = self.ts.generate_msgdef(msgtype, ros_version=1)
                name = msgtype.replace("/msg/", "/")
                self.schemas[msgtype] = self.w.register_schema(name=name, encoding="ros1msg", data=msgdef.encode())
            conn = self.w.register_channel(topic=topic, message_encoding="ros1", schema_id=self.schemas[msgtype])
        else:
            conn = self.w.add_connection(topic, msgtype, typestore=self.ts)
        self.conns[topic] = conn
        return conn

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        if self.version == 1:
            return bytes(self.ts.serialize_ros1(msg, msgtype))
        return bytes(self.ts.serialize_cdr(msg, msgtype))

    def write(self, topic: str, msgtype: str, t_ns: int, data: bytes) -> None:
        conn = self._conn(topic, msgtype)
        if self.storage == "mcap-ros1":
            self.w.add_message(channel_id=conn, log_time=t_ns, data=data, publish_time=t_ns)
        else:
            self.w.write(conn, t_ns, data)

    def close(self) -> None:
        if self.storage == "mcap-ros1":
            self.w.finish()
            self._file.close()
        else:
            self.w.close()


def _topics(layout: Layout, version: int, transport: Transport) -> dict[str, str]:
    if layout == "realsense":
        sensor, depth = "/device_0/sensor_0", "/device_0/sensor_0/Depth_0"
        return {
            "depth": f"{depth}/image/data",
            "info": f"{depth}/info/camera_info" if version == 1 else f"{depth}/camera_info",
            "stream": f"{depth}/info",
            "units": f"{sensor}/option/Depth Units/value" if version == 1 else f"{sensor}/option/Depth_Units/value",
            "color": "/device_0/sensor_1/Color_0/image/data",
            "color_info": "/device_0/sensor_1/Color_0/info/camera_info"
            if version == 1
            else "/device_0/sensor_1/Color_0/camera_info",
            "depth_tf": f"{depth}/tf/0",
            "color_tf": "/device_0/sensor_1/Color_0/tf/0",
        }
    prefix = "/camera" if version == 1 else "/camera/camera"
    depth = f"{prefix}/depth/image_rect_raw"
    if transport == "points":
        depth = f"{prefix}/depth/points"
    return {
        "depth": depth if transport in ("raw", "points") else f"{depth}/compressedDepth",
        "info": f"{prefix}/depth/camera_info",
        "color": f"{prefix}/color/image_raw",
        "color_info": f"{prefix}/color/camera_info",
    }


def _write_extrinsics(
    sink: _Sink, layout: Layout, topics: dict[str, str], t_ns: int, depth_to_color: tuple[np.ndarray, np.ndarray]
) -> None:
    """The recorder's per-stream transforms from the depth stream, or the driver's /tf_static tree."""
    rot, trans = (np.asarray(a, dtype=np.float64) for a in depth_to_color)
    ts = sink.ts
    if layout == "realsense":
        ident = enc.transform_msg(ts, np.eye(3), np.zeros(3))
        sink.write(topics["depth_tf"], _TRANSFORM, t_ns, sink.serialize(ident, _TRANSFORM))
        color_tf = enc.transform_msg(ts, rot, trans)
        sink.write(topics["color_tf"], _TRANSFORM, t_ns, sink.serialize(color_tf, _TRANSFORM))
        return
    # depth_to_color = O^-1 C^-1 O, with O the optical rotation and C the colour frame's pose in camera_link
    e = np.eye(4)
    e[:3, :3], e[:3, 3] = rot, trans
    o = np.eye(4)
    o[:3, :3] = _OPTICAL
    c = np.linalg.inv(o @ e @ np.linalg.inv(o))
    edges = [
        ("camera_link", "camera_depth_frame", np.eye(3), np.zeros(3)),
        ("camera_depth_frame", "camera_depth_optical_frame", _OPTICAL, np.zeros(3)),
        ("camera_link", "camera_color_frame", c[:3, :3], c[:3, 3]),
        ("camera_color_frame", "camera_color_optical_frame", _OPTICAL, np.zeros(3)),
    ]
    msg = enc.tf_message(ts, sink.version, t_ns, edges)
    sink.write("/tf_static", _TF, t_ns, sink.serialize(msg, _TF))


def write_recording(
    path: str | Path,
    depth: Sequence[np.ndarray],
    *,
    layout: Layout = "driver",
    storage: Storage = "ros1",
    transport: Transport = "raw",
    encoding: str | None = None,
    depth_units_m: float = 0.001,
    fps: float = 30.0,
    intrinsics: tuple[float, float, float, float] | None = None,
    camera_info: bool = True,
    color: Sequence[np.ndarray] | None = None,
    color_offset_ns: int = 0,
    color_transport: Literal["raw", "jpeg", "png"] = "raw",
    color_encoding: Literal["rgb8", "bgr8"] = "rgb8",
    trailing_depth_units: Sequence[float] | None = None,
    start_ns: int = 1_700_000_000_000_000_000,
    color_intrinsics: tuple[float, float, float, float] | None = None,
    depth_to_color: tuple[np.ndarray, np.ndarray] | None = None,
    depth_topic: str | None = None,
    compression: Compression = "none",
    chunk_bytes: int = 0,
    cloud_axes: Literal["optical", "body"] = "optical",
) -> Path:
    """Write `depth` frames (uint16 sensor units, or float32 metres for 32FC1) as a recording.

    `trailing_depth_units` appends one float32 per depth message after ``data`` (librealsense
    >= 2.49 layout). Colour frames (RGB uint8) get stamps ``color_offset_ns`` after depth's.
    `color_intrinsics` adds the colour camera_info, `depth_to_color` (rotation, translation:
    ``p_color = R p_depth + t``) the extrinsics. ``transport="points"`` writes organised
    PointCloud2 clouds of float32 metres (`depth` / units) instead of depth images, in the
    optical frame (z forward) or, with ``cloud_axes="body"``, a REP 103 body frame (x forward).
    `compression` and `chunk_bytes` set ROS1 chunking (`chunk_bytes` also MCAP's chunk size).
    Returns the path to hand to the ingester (the ROS2 folder for sqlite3/mcap storage).
    """
    out = Path(path)
    sink = _Sink(out, storage, compression, chunk_bytes)
    topics = _topics(layout, sink.version, transport)
    if depth_topic:
        topics["depth"] = depth_topic
        topics["info"] = f"{depth_topic.rsplit('/', 1)[0]}/camera_info"
    ts, v = sink.ts, sink.version
    h, w = depth[0].shape
    k = intrinsics or (w * 0.6, w * 0.6, (w - 1) / 2, (h - 1) / 2)
    period = round(1e9 / fps)
    try:
        if layout == "realsense":
            stream = enc.stream_info_msg(ts, int(fps), "mono16")
            sink.write(topics["stream"], _STREAM, start_ns, sink.serialize(stream, _STREAM))
            sink.write(topics["units"], _F32, start_ns, sink.serialize(enc.float32_msg(ts, depth_units_m), _F32))
        model = "Brown Conrady" if layout == "realsense" else "plumb_bob"
        if camera_info:
            info = enc.camera_info_msg(ts, v, start_ns, w, h, k, model, "camera_depth_optical_frame")
            sink.write(topics["info"], _INFO, start_ns, sink.serialize(info, _INFO))
        if color is not None and color_intrinsics is not None:
            ch, cw = color[0].shape[:2]
            cinfo = enc.camera_info_msg(ts, v, start_ns, cw, ch, color_intrinsics, model, "camera_color_optical_frame")
            sink.write(topics["color_info"], _INFO, start_ns, sink.serialize(cinfo, _INFO))
        if depth_to_color is not None:
            _write_extrinsics(sink, layout, topics, start_ns, depth_to_color)
        for i, frame in enumerate(depth):
            t = start_ns + (i + 1) * period
            if transport == "points":
                metres = frame if frame.dtype == np.float32 else frame.astype(np.float32) * np.float32(depth_units_m)
                cloud = enc.pointcloud_msg(ts, v, t, metres, k, cloud_axes)
                sink.write(topics["depth"], _CLOUD, t, sink.serialize(cloud, _CLOUD))
            elif transport == "raw":
                default = "mono16" if layout == "realsense" else "16UC1"
                px_encoding = encoding or ("32FC1" if frame.dtype == np.float32 else default)
                data = sink.serialize(enc.image_msg(ts, v, t, frame, px_encoding), _IMAGE)
                if trailing_depth_units is not None:
                    data += struct.pack("<f", trailing_depth_units[i])
                sink.write(topics["depth"], _IMAGE, t, data)
            else:
                fmt, payload = enc.encode_compressed_depth(frame, transport)
                msg = enc.compressed_msg(ts, v, t, fmt, payload)
                sink.write(topics["depth"], _COMPRESSED, t, sink.serialize(msg, _COMPRESSED))
            if color is not None and i < len(color):
                tc = t + color_offset_ns
                rgb = color[i]
                if color_transport == "raw":
                    px = rgb[:, :, ::-1] if color_encoding == "bgr8" else rgb
                    msg = enc.image_msg(ts, v, tc, px, color_encoding)
                    sink.write(topics["color"], _IMAGE, tc, sink.serialize(msg, _IMAGE))
                else:
                    fmt, payload = enc.encode_compressed_color(rgb, color_transport)
                    msg = enc.compressed_msg(ts, v, tc, fmt, payload)
                    sink.write(f"{topics['color']}/compressed", _COMPRESSED, tc, sink.serialize(msg, _COMPRESSED))
    finally:
        sink.close()
    return out


def write_demo_recording(path: Path, n_frames: int = 30) -> Path:
    """A small realistic librealsense-style ROS1 bag: a 424x240 synthetic room with thin rods, colour, 30 fps."""
    h, w = 240, 424
    frames = synthetic_frames(n_frames, h, w, seed=7)
    depth = [np.round(f.depth_m * 1000.0).astype(np.uint16) for f in frames]
    color = []
    for f in frames:
        shade = np.clip(255 - f.depth_m * 25, 0, 255).astype(np.uint8)
        rgb = np.stack([shade, shade // 2 + 60, 255 - shade], axis=-1)
        rgb[f.instances > 0] = (220, 80, 40)
        color.append(rgb)
    fx = w / (2 * np.tan(np.radians(HFOV_DEG) / 2))
    return write_recording(
        path,
        depth,
        layout="realsense",
        storage="ros1",
        color=color,
        color_offset_ns=2_000_000,
        intrinsics=(fx, fx, (w - 1) / 2, (h - 1) / 2),
        fps=30.0,
    )
