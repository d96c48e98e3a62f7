"""Finding the depth, colour and calibration streams of a recording by topic pattern.

librealsense recorder: ``/device_N/sensor_M/Depth_K/image/data`` with calibration at
``.../Depth_K/info/camera_info`` (ROS1) or ``.../Depth_K/camera_info`` (ROS2) and depth
units at ``/device_N/sensor_M/option/Depth Units/value`` (``Depth_Units`` in ROS2).
realsense-ros driver: any Image/CompressedImage topic naming ``depth``
(``/camera/depth/image_rect_raw``, ``/camera/aligned_depth_to_color/image_raw``,
``/camera/camera/...``), its ``camera_info`` beside it; a ``compressedDepth`` transport of
a raw topic that is also recorded counts as the same stream (the raw one is read).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from depthkit.ingest.errors import IngestError
from depthkit.ingest.ros.pointcloud import POINTCLOUD2
from depthkit.ingest.ros.reader import TopicInfo

__all__ = ["CAMERA_INFO", "COMPRESSED", "IMAGE", "Streams", "find_streams", "has_depth_stream"]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
_RS_STREAM = re.compile(r"^(?P<sensor>/device_\d+/sensor_\d+)/(?P<stream>[A-Za-z]+)_\d+/image/data$")
_TRANSPORTS = ("/compressedDepth", "/compressed")
_NOT_DEPTH = ("colorized", "confidence", "/points", "disparity")


@dataclass(frozen=True)
class Streams:
    kind: str  # "realsense" (librealsense recorder) or "ros" (driver)
    depth: TopicInfo
    depth_info: str | None
    color: TopicInfo | None
    depth_units_topic: str | None
    stream_info: str | None  # realsense_msgs/StreamInfo of the depth stream (fps)


def _base(topic: str) -> str:
    for suffix in _TRANSPORTS:
        if topic.endswith(suffix):
            return topic[: -len(suffix)]
    return topic


def _pick(candidates: list[TopicInfo], path: Path, what: str, flag: str) -> TopicInfo | None:
    """One stream per base topic (raw preferred over its transports); more than one is an error."""
    groups: dict[str, list[TopicInfo]] = {}
    for c in candidates:
        groups.setdefault(_base(c.topic), []).append(c)
    chosen = [min(g, key=lambda c: (c.msgtype != IMAGE, c.count == 0)) for g in groups.values()]
    if not chosen:
        return None
    if len(chosen) > 1:
        names = ", ".join(f"{c.topic} ({c.count} messages)" for c in sorted(chosen, key=lambda c: c.topic))
        raise IngestError(f"{path}: several {what} streams ({names}); pick one with {flag} TOPIC")
    return chosen[0]


def _named(topics: dict[str, TopicInfo], topic: str, path: Path, what: str, flag: str) -> TopicInfo:
    info = topics.get(topic)
    if info is None:
        images = ", ".join(sorted(t for t, i in topics.items() if i.msgtype in (IMAGE, COMPRESSED))) or "none"
        raise IngestError(f"{path}: no topic {topic!r} for {flag} (image topics: {images})")
    if info.msgtype not in (IMAGE, COMPRESSED) and not (what == "depth" and info.msgtype == POINTCLOUD2):
        raise IngestError(f"{path}: {what} topic {topic!r} is {info.msgtype}, not an image")
    return info


def _is_depth(t: TopicInfo) -> bool:
    m = _RS_STREAM.match(t.topic)
    if m:
        return m["stream"] == "Depth"
    low = t.topic.lower()
    if t.msgtype == COMPRESSED and not t.topic.endswith("/compressedDepth"):
        return False
    return "depth" in low and not any(x in low for x in _NOT_DEPTH)


def _is_color(t: TopicInfo) -> bool:
    m = _RS_STREAM.match(t.topic)
    if m:
        return m["stream"] == "Color"
    low = t.topic.lower()
    if t.topic.endswith("/compressedDepth") or "depth" in low:
        return False
    return ("color" in low or "rgb" in low) and "infra" not in low


def has_depth_stream(topics: dict[str, TopicInfo]) -> bool:
    """Whether any topic holding messages looks like depth (an image or an organised cloud)."""
    return any(
        t.count > 0 and ((t.msgtype in (IMAGE, COMPRESSED) and _is_depth(t)) or t.msgtype == POINTCLOUD2)
        for t in topics.values()
    )


def find_streams(
    topics: dict[str, TopicInfo], path: Path, *, depth_topic: str | None = None, color_topic: str | None = None
) -> Streams:
    """The streams to ingest; raises `IngestError` when none or several candidates exist."""
    images = [t for t in topics.values() if t.msgtype in (IMAGE, COMPRESSED)]
    if depth_topic:
        depth: TopicInfo | None = _named(topics, depth_topic, path, "depth", "--depth-topic")
    else:
        candidates = [t for t in images if _is_depth(t)]
        # `ros2 bag record -a` lists transports nobody published (colour/infra compressedDepth)
        depth = _pick([t for t in candidates if t.count > 0], path, "depth", "--depth-topic")
        if depth is None and candidates:
            names = ", ".join(sorted(t.topic for t in candidates))
            raise IngestError(f"{path}: depth topics hold no messages ({names}); name another with --depth-topic")
    if depth is None:  # no depth image: an organised point cloud (Kinect, ZED, stereo drivers)
        clouds = [t for t in topics.values() if t.msgtype == POINTCLOUD2 and t.count > 0]
        depth = _pick(clouds, path, "point cloud", "--depth-topic")
    if depth is None:
        listed = ", ".join(sorted(t.topic for t in images)) or "none"
        raise IngestError(f"{path}: no depth stream found (image topics: {listed}); name one with --depth-topic")
    if color_topic:
        color: TopicInfo | None = _named(topics, color_topic, path, "colour", "--color-topic")
    else:
        color = _pick([t for t in images if _is_color(t) and t.count > 0], path, "colour", "--color-topic")
    m = _RS_STREAM.match(depth.topic)
    if m:
        prefix = depth.topic[: -len("/image/data")]
        info_candidates = [f"{prefix}/info/camera_info", f"{prefix}/camera_info"]
        units = [f"{m['sensor']}/option/Depth Units/value", f"{m['sensor']}/option/Depth_Units/value"]
        units_topic = next((u for u in units if u in topics), None)
        stream_info = f"{prefix}/info" if f"{prefix}/info" in topics else None
        kind = "realsense"
    else:
        base = _base(depth.topic)
        parent = base.rsplit("/", 1)[0]
        info_candidates = [f"{parent}/camera_info", f"{base}/camera_info"]
        units_topic = None
        stream_info = None
        kind = "ros"
    info = next((t for t in info_candidates if t in topics and topics[t].msgtype == CAMERA_INFO), None)
    return Streams(kind, depth, info, color, units_topic, stream_info)
