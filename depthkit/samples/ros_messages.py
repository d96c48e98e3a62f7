"""Building ROS image and camera messages, for writing sample recordings (demo, benchmarks, tests).

The inverse of `depthkit.ingest.ros.decode`, written independently of it so that a test of
the reader does not check the reader against itself: messages go through rosbags' own
serializers, compressedDepth follows the image_transport plugin's layout (12-byte header,
PNG or ``cols, rows`` + RVL words) and RVL is a direct rendering of its reference encoder.
"""

from __future__ import annotations

import struct
from functools import lru_cache
from typing import Any, Literal

import cv2
import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

__all__ = [
    "STREAM_INFO_MSG",
    "RosVersion",
    "camera_info_msg",
    "compressed_msg",
    "encode_compressed_color",
    "encode_compressed_depth",
    "encode_rvl",
    "float32_msg",
    "image_msg",
    "pointcloud_msg",
    "points_msg",
    "quaternion",
    "stream_info_msg",
    "tf_message",
    "transform_msg",
    "typestore_for",
]

RosVersion = Literal[1, 2]
STREAM_INFO_MSG = "uint32 fps\nstring encoding\nbool is_recommended\n"
TF_MESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"


@lru_cache(maxsize=2)
def typestore_for(version: RosVersion) -> Typestore:
    """The standard types of ROS1 Noetic or ROS2 Humble, plus StreamInfo and ``tf2_msgs/msg/TFMessage``."""
    store = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(STREAM_INFO_MSG, "realsense_msgs/msg/StreamInfo"))
    if "tf2_msgs/msg/TFMessage" not in store.fielddefs:
        store.register(get_types_from_msg(TF_MESSAGE_MSG, "tf2_msgs/msg/TFMessage"))
    return store


def _header(ts: Typestore, stamp_ns: int, version: RosVersion, frame_id: str = "camera") -> Any:
    t = ts.types["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    header = ts.types["std_msgs/msg/Header"]
    return header(seq=0, stamp=t, frame_id=frame_id) if version == 1 else header(stamp=t, frame_id=frame_id)


def image_msg(ts: Typestore, version: RosVersion, stamp_ns: int, pixels: np.ndarray, encoding: str) -> Any:
    """A sensor_msgs/Image holding `pixels` (little-endian, rows packed)."""
    px = np.ascontiguousarray(pixels)
    h, w = px.shape[:2]
    return ts.types["sensor_msgs/msg/Image"](
        header=_header(ts, stamp_ns, version),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=w * px.dtype.itemsize * (px.shape[2] if px.ndim == 3 else 1),
        data=px.view(np.uint8).ravel(),
    )


def compressed_msg(ts: Typestore, version: RosVersion, stamp_ns: int, fmt: str, data: bytes) -> Any:
    return ts.types["sensor_msgs/msg/CompressedImage"](
        header=_header(ts, stamp_ns, version), format=fmt, data=np.frombuffer(data, dtype=np.uint8)
    )


def camera_info_msg(
    ts: Typestore,
    version: RosVersion,
    stamp_ns: int,
    width: int,
    height: int,
    k: tuple[float, float, float, float],
    distortion_model: str = "plumb_bob",
    frame_id: str = "camera",
) -> Any:
    fx, fy, cx, cy = k
    kmat = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], dtype=np.float64)
    proj = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], dtype=np.float64)
    fields: dict[str, Any] = {
        "header": _header(ts, stamp_ns, version, frame_id),
        "height": height,
        "width": width,
        "distortion_model": distortion_model,
        "binning_x": 0,
        "binning_y": 0,
        "roi": ts.types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        ),
    }
    names = ("D", "K", "R", "P") if version == 1 else ("d", "k", "r", "p")
    values = (np.zeros(5), kmat, np.eye(3).ravel(), proj)
    fields.update(dict(zip(names, values, strict=True)))
    return ts.types["sensor_msgs/msg/CameraInfo"](**fields)


def quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method: the largest diagonal term first)."""
    m = np.asarray(rotation, dtype=np.float64)
    tr = float(np.trace(m))
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        v = [0.0, 0.0, 0.0]
        v[i] = 0.25 * s
        v[j] = (m[j, i] + m[i, j]) / s
        v[k] = (m[k, i] + m[i, k]) / s
        q = (v[0], v[1], v[2], (m[k, j] - m[j, k]) / s)
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


def transform_msg(ts: Typestore, rotation: np.ndarray, translation: np.ndarray) -> Any:
    """geometry_msgs/Transform of ``p_to = rotation @ p_from + translation``."""
    x, y, z, w = quaternion(rotation)
    t = [float(v) for v in np.asarray(translation).ravel()]
    return ts.types["geometry_msgs/msg/Transform"](
        translation=ts.types["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2]),
        rotation=ts.types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
    )


def tf_message(
    ts: Typestore, version: RosVersion, stamp_ns: int, edges: list[tuple[str, str, np.ndarray, np.ndarray]]
) -> Any:
    """tf2_msgs/TFMessage of (parent, child, rotation, translation): each child's pose in its parent."""
    stamped = ts.types["geometry_msgs/msg/TransformStamped"]
    transforms = [
        stamped(header=_header(ts, stamp_ns, version, parent), child_frame_id=child, transform=transform_msg(ts, r, t))
        for parent, child, r, t in edges
    ]
    return ts.types["tf2_msgs/msg/TFMessage"](transforms=transforms)


def pointcloud_msg(
    ts: Typestore,
    version: RosVersion,
    stamp_ns: int,
    depth_m: np.ndarray,
    k: tuple[float, float, float, float],
    axes: Literal["optical", "body"] = "optical",
) -> Any:
    """An organised sensor_msgs/PointCloud2 of a depth image (x, y, z float32, 16-byte points, NaN invalid).

    ``axes="optical"``: z forward, x right, y down; ``"body"`` (REP 103, as the ZED wrapper
    publishes): x forward, y left, z up.
    """
    fx, fy, cx, cy = k
    h, w = depth_m.shape
    z = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, np.nan).astype(np.float32)
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    right = (u - np.float32(cx)) / np.float32(fx) * z
    down = (v - np.float32(cy)) / np.float32(fy) * z
    xyz = np.stack([right, down, z] if axes == "optical" else [z, -right, -down], axis=-1)
    frame = "camera_depth_optical_frame" if axes == "optical" else "camera_depth_frame"
    return points_msg(ts, version, stamp_ns, xyz, frame)


def points_msg(ts: Typestore, version: RosVersion, stamp_ns: int, xyz: np.ndarray, frame_id: str) -> Any:
    """An organised sensor_msgs/PointCloud2 of an (h, w, 3) array of points (float32, 16-byte points)."""
    h, w = xyz.shape[:2]
    points = np.zeros((h, w, 4), np.float32)
    points[..., :3] = xyz
    field = ts.types["sensor_msgs/msg/PointField"]
    fields = [field(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")]
    return ts.types["sensor_msgs/msg/PointCloud2"](
        header=_header(ts, stamp_ns, version, frame_id),
        height=h,
        width=w,
        fields=fields,
        is_bigendian=False,
        point_step=16,
        row_step=16 * w,
        data=points.view(np.uint8).ravel(),
        is_dense=False,
    )


def float32_msg(ts: Typestore, value: float) -> Any:
    return ts.types["std_msgs/msg/Float32"](data=value)


def stream_info_msg(ts: Typestore, fps: int, encoding: str) -> Any:
    return ts.types["realsense_msgs/msg/StreamInfo"](fps=fps, encoding=encoding, is_recommended=False)


class _VleWriter:
    def __init__(self) -> None:
        self.words: list[int] = []
        self.word = 0
        self.nibbles = 0

    def put(self, value: int) -> None:
        while True:
            nibble = value & 0x7
            value >>= 3
            if value:
                nibble |= 0x8
            self.word = ((self.word << 4) | nibble) & 0xFFFFFFFF
            self.nibbles += 1
            if self.nibbles == 8:
                self.words.append(self.word)
                self.word = 0
                self.nibbles = 0
            if not value:
                break

    def finish(self) -> bytes:
        if self.nibbles:
            self.words.append((self.word << (4 * (8 - self.nibbles))) & 0xFFFFFFFF)
        return struct.pack(f"<{len(self.words)}I", *self.words)


def encode_rvl(values: np.ndarray) -> bytes:
    """RVL-compress a flat uint16 array (zero runs, then zigzag deltas of the non-zero runs)."""
    data = [int(v) for v in np.asarray(values, dtype=np.uint16).ravel()]
    out = _VleWriter()
    previous = 0
    i, n = 0, len(data)
    while i < n:
        zeros = 0
        while i < n and data[i] == 0:
            zeros += 1
            i += 1
        out.put(zeros)
        j = i
        while j < n and data[j] != 0:
            j += 1
        out.put(j - i)
        for current in data[i:j]:
            delta = current - previous
            out.put(2 * delta if delta >= 0 else -2 * delta - 1)
            previous = current
        i = j
    return out.finish()


def encode_compressed_depth(
    depth: np.ndarray,
    method: Literal["png", "rvl"],
    *,
    depth_max: float = 10.0,
    depth_quantization: float = 100.0,
) -> tuple[str, bytes]:
    """(format, data) of the compressedDepth transport for uint16 (16UC1) or float32 metres (32FC1)."""
    if depth.dtype == np.uint16:
        raw_encoding = "16UC1"
        header = struct.pack("<iff", 0, 0.0, 0.0)
        q = depth
    elif depth.dtype == np.float32:
        raw_encoding = "32FC1"
        quant_a = np.float32(depth_quantization * (depth_quantization + 1.0))
        quant_b = np.float32(1.0 - quant_a / np.float32(depth_max))
        with np.errstate(divide="ignore", invalid="ignore"):
            ok = np.isfinite(depth) & (depth > 0) & (depth < depth_max)
            q = np.where(ok, quant_a / np.where(ok, depth, 1.0) + quant_b, 0).astype(np.uint16)
        header = struct.pack("<iff", 0, float(quant_a), float(quant_b))
    else:
        raise ValueError(f"compressedDepth takes uint16 or float32 depth, got {depth.dtype}")
    if method == "png":
        ok, buf = cv2.imencode(".png", q, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if not ok:
            raise ValueError("PNG encoding failed")
        body = buf.tobytes()
    else:
        h, w = q.shape
        body = struct.pack("<II", w, h) + encode_rvl(q)
    return f"{raw_encoding}; compressedDepth {method}", header + body


def encode_compressed_color(rgb: np.ndarray, method: Literal["jpeg", "png"] = "jpeg") -> tuple[str, bytes]:
    """(format, data) of the ``compressed`` image transport for an RGB image."""
    ok, buf = cv2.imencode(".jpg" if method == "jpeg" else ".png", np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise ValueError(f"{method} encoding failed")
    return f"rgb8; {method} compressed bgr8", buf.tobytes()
