"""Before decoding: calibration and depth units, which frames to read, and colour pairing.

Colour is paired with each depth frame by the nearest header stamp within half a frame
period of the depth stream (from its StreamInfo fps, else the median stamp interval).
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from depthkit.geometry import Intrinsics
from depthkit.ingest.errors import IngestError
from depthkit.ingest.ros import decode as dec
from depthkit.ingest.ros.options import IngestOptions
from depthkit.ingest.ros.reader import Recording
from depthkit.ingest.ros.topics import Streams

__all__ = ["Plan", "Static", "plan_frames", "read_static", "select_frames", "stamp_or_log_time"]


@dataclass
class Static:
    intrinsics: Intrinsics | None
    info_size: tuple[int, int] | None
    distortion_model: str | None
    distortion: list[float]
    depth_units: float | None
    fps: float | None


def read_static(rec: Recording, streams: Streams) -> Static:
    topics = [t for t in (streams.depth_info, streams.depth_units_topic, streams.stream_info) if t]
    out = Static(None, None, None, [], None, None)
    if not topics:
        return out
    seen: set[str] = set()
    for topic, _, raw in rec.messages(topics):
        if topic in seen:
            continue
        seen.add(topic)
        msg = rec.deserialize(raw, rec.topics[topic].msgtype)
        if topic == streams.depth_info:
            k = np.asarray(getattr(msg, "K", None) if hasattr(msg, "K") else msg.k, dtype=np.float64)
            if k.size == 9 and k[0] > 0 and k[4] > 0:
                out.intrinsics = Intrinsics(float(k[0]), float(k[4]), float(k[2]), float(k[5]))
                out.info_size = (int(msg.height), int(msg.width))
            out.distortion_model = str(msg.distortion_model)
            d = getattr(msg, "D", None) if hasattr(msg, "D") else msg.d
            out.distortion = [float(v) for v in np.asarray(d).ravel()]
        elif topic == streams.depth_units_topic:
            value = float(f"{float(msg.data):.7g}")  # a float32: its shortest decimal
            out.depth_units = value if value > 0 else None
        elif topic == streams.stream_info:
            fps = float(getattr(msg, "fps", 0) or 0)
            out.fps = fps if fps > 0 else None
        if len(seen) == len(topics):
            break
    return out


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
    for topic, log_ns, raw in rec.messages(topics):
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
        period = float(np.median(np.diff(np.sort(np.asarray(depth_stamps, dtype=np.int64)))))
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
