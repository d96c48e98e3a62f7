"""Before decoding: calibration and depth units, which frames to read, and colour pairing.

Colour is paired with each depth frame by the nearest header stamp within half a frame
period of the depth stream (from its StreamInfo fps, else the median stamp interval).
The stamps come from `Recording.heads`: in an indexed ROS1 bag with uncompressed chunks
(what ``rosbag record`` writes by default) a few bytes of each message are
read in place, so this pass costs almost nothing beside the main one. The colour camera's
intrinsics and the depth-to-colour extrinsics are read here too, for
`depthkit.ingest.ros.align`.
"""

from __future__ import annotations

import bisect
import contextlib
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from depthkit.geometry import Intrinsics
from depthkit.ingest.errors import IngestError
from depthkit.ingest.ros import decode as dec
from depthkit.ingest.ros.align import Extrinsics, chain_transform, extrinsics_from_transform
from depthkit.ingest.ros.options import IngestOptions
from depthkit.ingest.ros.pointcloud import POINTCLOUD2, CloudAxes, first_cloud_intrinsics
from depthkit.ingest.ros.reader import Recording
from depthkit.ingest.ros.topics import Streams

__all__ = [
    "TF_STATIC",
    "Plan",
    "Static",
    "color_info_topic",
    "color_intrinsics_at",
    "depth_intrinsics_at",
    "plan_frames",
    "read_static",
    "select_frames",
    "stamp_or_log_time",
]

TF_STATIC = "/tf_static"


@dataclass
class Static:
    intrinsics: Intrinsics | None
    info_size: tuple[int, int] | None
    distortion_model: str | None
    distortion: list[float]
    depth_units: float | None
    fps: float | None
    color_intrinsics: Intrinsics | None = None  # at the colour camera's info size
    color_info_size: tuple[int, int] | None = None
    depth_to_color: Extrinsics | None = None
    extrinsics_from: str | None = None  # "realsense" (recorder tf topics) or "tf_static"
    intrinsics_from: str | None = None  # "pointcloud" where fitted to a cloud's points
    cloud_axes: CloudAxes | None = None  # a point-cloud depth stream's convention, fitted to its points


def _camera_k(msg: Any) -> tuple[Intrinsics, tuple[int, int]] | None:
    k = np.asarray(msg.K if hasattr(msg, "K") else msg.k, dtype=np.float64)
    if k.size == 9 and k[0] > 0 and k[4] > 0:
        return Intrinsics(float(k[0]), float(k[4]), float(k[2]), float(k[5])), (int(msg.height), int(msg.width))
    return None


def color_info_topic(topics: Collection[str], streams: Streams) -> str | None:
    """The camera_info of the colour stream: beside it, as for depth."""
    if streams.color is None:
        return None
    topic = streams.color.topic
    if topic.endswith("/image/data"):
        prefix = topic[: -len("/image/data")]
        candidates = [f"{prefix}/info/camera_info", f"{prefix}/camera_info"]
    else:
        base = topic.removesuffix("/compressed")
        candidates = [f"{base.rsplit('/', 1)[0]}/camera_info", f"{base}/camera_info"]
    return next((t for t in candidates if t in topics), None)


def _rs_tf_topics(topics: Collection[str], image_topic: str) -> list[str]:
    prefix = image_topic.removesuffix("/image/data")
    return sorted(t for t in topics if t.startswith(f"{prefix}/tf/"))


def _rs_extrinsics(msg: Any, msgtype: str) -> Extrinsics:
    """A recorder tf message: geometry_msgs/Transform (ROS1) or the ROS2 writer's string payload."""
    if msgtype.endswith("/String"):
        fields = dict(part.split("=", 1) for part in str(msg.data).split(";") if "=" in part)
        rot = np.asarray([float(v) for v in fields["rotation"].split(",")], dtype=np.float64)
        t = np.asarray([float(v) for v in fields["translation"].split(",")], dtype=np.float64)
        return Extrinsics(rot.reshape(3, 3).T, t)  # rs2_extrinsics rotation is column-major
    return extrinsics_from_transform(msg)


def read_static(rec: Recording, streams: Streams) -> Static:
    """Calibration, depth units, fps and, where recorded, colour intrinsics and extrinsics.

    A point-cloud depth stream gets its axis convention fitted to its points, and without
    camera_info its intrinsics too.
    """
    out = _read_static_topics(rec, streams)
    if streams.depth.msgtype == POINTCLOUD2:
        found = first_cloud_intrinsics(rec, streams.depth.topic)
        if found is not None:
            out.cloud_axes = found.axes
            if out.intrinsics is None:
                out.intrinsics, out.info_size = found.intrinsics, found.size
                out.intrinsics_from = "pointcloud"
    return out


def _read_static_topics(rec: Recording, streams: Streams) -> Static:
    color_info = color_info_topic(rec.topics, streams)
    rs_tf: list[str] = []
    if streams.kind == "realsense" and streams.color is not None:
        rs_tf = _rs_tf_topics(rec.topics, streams.depth.topic) + _rs_tf_topics(rec.topics, streams.color.topic)
    tf_static = TF_STATIC if TF_STATIC in rec.topics and streams.color is not None else None
    topics = [
        t
        for t in (streams.depth_info, streams.depth_units_topic, streams.stream_info, color_info, tf_static, *rs_tf)
        if t
    ]
    out = Static(None, None, None, [], None, None)
    if not topics:
        return out
    want = {t: (rec.topics[t].count if t == tf_static else 1) for t in topics}
    seen: dict[str, int] = {}
    frames: dict[str, str] = {}
    tf_edges: dict[str, tuple[str, Extrinsics]] = {}
    rs_ext: dict[str, Extrinsics] = {}
    for topic, _, raw in rec.messages(topics):
        if seen.get(topic, 0) >= want[topic]:
            continue
        seen[topic] = seen.get(topic, 0) + 1
        msgtype = rec.topics[topic].msgtype
        try:
            msg = rec.deserialize(raw, msgtype)
        except IngestError:
            if topic in (tf_static, color_info, *rs_tf):  # optional calibration: without it, no alignment
                continue
            raise
        if topic == streams.depth_info:
            found = _camera_k(msg)
            if found:
                out.intrinsics, out.info_size = found
            out.distortion_model = str(msg.distortion_model)
            d = getattr(msg, "D", None) if hasattr(msg, "D") else msg.d
            out.distortion = [float(v) for v in np.asarray(d).ravel()]
            frames["depth"] = str(msg.header.frame_id)
        elif topic == streams.depth_units_topic:
            value = float(f"{float(msg.data):.7g}")  # a float32: its shortest decimal
            out.depth_units = value if value > 0 else None
        elif topic == streams.stream_info:
            fps = float(getattr(msg, "fps", 0) or 0)
            out.fps = fps if fps > 0 else None
        elif topic == color_info:
            found = _camera_k(msg)
            if found:
                out.color_intrinsics, out.color_info_size = found
            frames["color"] = str(msg.header.frame_id)
        elif topic == tf_static:
            for tr in getattr(msg, "transforms", []):
                child = str(tr.child_frame_id).lstrip("/")
                tf_edges[child] = (str(tr.header.frame_id).lstrip("/"), extrinsics_from_transform(tr.transform))
        elif topic in rs_tf:
            with contextlib.suppress(KeyError, ValueError):
                rs_ext[topic] = _rs_extrinsics(msg, msgtype)
        if all(seen.get(t, 0) >= n for t, n in want.items()):
            break
    _set_extrinsics(out, streams, rs_ext, tf_edges, frames)
    return out


def _set_extrinsics(
    out: Static,
    streams: Streams,
    rs_ext: dict[str, Extrinsics],
    tf_edges: dict[str, tuple[str, Extrinsics]],
    frames: dict[str, str],
) -> None:
    if streams.color is None:
        return
    if rs_ext:  # recorder: reference -> stream for each stream of one extrinsics group
        d_prefix = streams.depth.topic.removesuffix("/image/data") + "/tf/"
        c_prefix = streams.color.topic.removesuffix("/image/data") + "/tf/"
        for topic, ref_to_color in rs_ext.items():
            if not topic.startswith(c_prefix):
                continue
            ref_to_depth = rs_ext.get(d_prefix + topic[len(c_prefix) :])
            if ref_to_depth is not None:
                out.depth_to_color = ref_to_depth.inverse().then(ref_to_color)
                out.extrinsics_from = "realsense"
                return
    if tf_edges and frames.get("depth") and frames.get("color"):
        found = chain_transform(tf_edges, frames["depth"], frames["color"])
        if found is not None:
            out.depth_to_color = found
            out.extrinsics_from = "tf_static"


def depth_intrinsics_at(static: Static, override: Intrinsics | None, size: tuple[int, int]) -> Intrinsics | None:
    """Depth intrinsics at the decoded frame size: the flag's, else camera_info's rescaled to it."""
    if override is not None:
        return override
    return _rescaled(static.intrinsics, static.info_size, size)


def color_intrinsics_at(static: Static, size: tuple[int, int]) -> Intrinsics | None:
    """Colour intrinsics at the decoded colour size."""
    return _rescaled(static.color_intrinsics, static.color_info_size, size)


def _rescaled(k: Intrinsics | None, info: tuple[int, int] | None, size: tuple[int, int]) -> Intrinsics | None:
    if k is None or info is None or info == size or min(info) <= 0:
        return k
    sy, sx = size[0] / info[0], size[1] / info[1]
    return Intrinsics(k.fx * sx, k.fy * sy, (k.cx + 0.5) * sx - 0.5, (k.cy + 0.5) * sy - 0.5)


@dataclass
class Plan:
    """Which depth messages (by order) become frames, and the colour message paired with each."""

    selected: list[int]
    color_of: dict[int, int] = field(default_factory=dict)  # depth order -> colour order

    @property
    def paired(self) -> int:
        return len(self.color_of)


def stamp_or_log_time(topic_stamp: int, log_ns: int) -> int:
    return topic_stamp if topic_stamp > 0 else log_ns


def select_frames(stamps: Sequence[int], opts: IngestOptions) -> list[int]:
    chosen: list[int] = []
    last: int | None = None
    gap = round(opts.min_interval_s * 1e9)
    for i, t in enumerate(stamps):
        if i % opts.every:
            continue
        if last is not None and gap and t - last < gap:
            continue
        chosen.append(i)
        last = t
        if opts.max_frames is not None and len(chosen) >= opts.max_frames:
            break
    return chosen


def plan_frames(rec: Recording, streams: Streams, opts: IngestOptions, fps: float | None) -> Plan:
    """Frame selection and colour pairing: one pass over header stamps, where they matter."""
    if streams.color is None and not opts.min_interval_s:
        stop = streams.depth.count if opts.max_frames is None else opts.max_frames * opts.every
        return Plan(list(range(0, min(stop, streams.depth.count), opts.every)))
    depth_stamps: list[int] = []
    color_stamps: list[int] = []
    topics = [streams.depth.topic] + ([streams.color.topic] if streams.color else [])
    for topic, log_ns, raw in rec.heads(topics):
        try:
            stamp = stamp_or_log_time(dec.parse_stamp(raw, rec.serialization), log_ns)
        except dec.DecodeError as exc:
            raise IngestError(f"{rec.path}: {topic}: message without a readable header ({exc})") from None
        (depth_stamps if topic == streams.depth.topic else color_stamps).append(stamp)
    plan = Plan(select_frames(depth_stamps, opts))
    if not color_stamps:
        return plan
    if fps:
        period = 1e9 / fps
    elif len(depth_stamps) > 1:
        gaps = np.diff(np.sort(np.asarray(depth_stamps, dtype=np.int64))).astype(np.float64)
        period = float(np.median(gaps))
    else:
        period = float("inf")
    order = sorted(range(len(color_stamps)), key=color_stamps.__getitem__)
    sorted_stamps = [color_stamps[j] for j in order]
    for i in plan.selected:
        t = depth_stamps[i]
        k = bisect.bisect_left(sorted_stamps, t)
        near = [c for c in (k - 1, k) if 0 <= c < len(sorted_stamps)]
        best = min(near, key=lambda c: abs(sorted_stamps[c] - t))
        if abs(sorted_stamps[best] - t) <= period / 2:
            plan.color_of[i] = order[best]
    return plan
