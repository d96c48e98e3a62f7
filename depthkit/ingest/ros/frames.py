"""The main pass over a recording: decoded depth fitted to the store size, with its colour."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.geometry import fit_depth
from depthkit.ingest.common import only_readings
from depthkit.ingest.errors import IngestError
from depthkit.ingest.ros import decode as dec
from depthkit.ingest.ros.options import IngestOptions
from depthkit.ingest.ros.plan import Plan, Static, stamp_or_log_time
from depthkit.ingest.ros.pointcloud import AXES_WORDS, POINTCLOUD2, decode_cloud
from depthkit.ingest.ros.reader import Recording
from depthkit.ingest.ros.registration import ColorRegistration
from depthkit.ingest.ros.topics import IMAGE, Streams
from depthkit.store import Store

__all__ = ["Frame", "FramePass", "decode_color", "decode_depth"]


def decode_depth(
    raw: bytes | memoryview, msgtype: str, serialization: Any
) -> tuple[int, np.ndarray, str, float | None]:
    if msgtype == IMAGE:
        img = dec.parse_image(raw, serialization)
        return img.stamp_ns, dec.depth_raw(img), img.encoding, img.depth_units
    cmsg = dec.parse_compressed(raw, serialization)
    arr, encoding = dec.decode_compressed_depth(cmsg)
    return cmsg.stamp_ns, arr, encoding, None


def decode_color(raw: bytes | memoryview, msgtype: str, serialization: Any) -> np.ndarray:
    if msgtype == IMAGE:
        return dec.color_rgb(dec.parse_image(raw, serialization))
    return dec.decode_compressed_color(dec.parse_compressed(raw, serialization))


@dataclass
class Frame:
    index: int
    stamp_ns: int
    depth_m: np.ndarray
    color_index: int | None


class FramePass:
    """State of one recording's main pass."""

    def __init__(
        self,
        store: Store,
        path: Path,
        rec: Recording,
        streams: Streams,
        opts: IngestOptions,
        static: Static | None = None,
    ) -> None:
        self.store = store
        self.path = path
        self.rec = rec
        self.streams = streams
        self.opts = opts
        self.hw = (store.meta.height, store.meta.width)
        self.size: tuple[int, int] | None = None
        self.color_size: tuple[int, int] | None = None
        self.encoding: str | None = None
        self.units_seen: set[float] = set()
        self.skipped: list[tuple[int, int, str]] = []  # bad depth frames: (index, stamp ns, why)
        self.color_skipped = 0  # bad colour frames, stored as black
        self.registration = ColorRegistration(path, streams, opts, static, self.hw)

    def frames(self, plan: Plan, units: float) -> Iterator[tuple[Frame, np.ndarray | None]]:
        """Fitted frames in order, each with its fitted colour (or None)."""
        depth_t = self.streams.depth
        color_t = self.streams.color if plan.color_of else None
        wanted = set(plan.selected)
        last_use: dict[int, int] = {}
        for i in plan.selected:
            if i in plan.color_of:
                last_use[plan.color_of[i]] = i
        cache: dict[int, np.ndarray] = {}
        pending: deque[Frame] = deque()
        di = ci = 0
        stop = plan.selected[-1] if plan.selected else -1
        topics = [depth_t.topic] + ([color_t.topic] if color_t else [])
        for topic, log_ns, raw in self.rec.messages(topics):
            if topic == depth_t.topic:
                i, di = di, di + 1
                if i in wanted and (frame := self._depth(i, raw, log_ns, units, plan.color_of.get(i))) is not None:
                    pending.append(frame)
            else:
                j, ci = ci, ci + 1
                if j in last_use:
                    cache[j] = self._color(j, raw)
            while pending and (pending[0].color_index is None or pending[0].color_index in cache):
                yield self._registered(*self._pop(pending, cache, last_use, self.hw))
            if di > stop and not pending:
                return
        while pending:
            yield self._registered(*self._pop(pending, cache, last_use, self.hw))

    def _registered(self, frame: Frame, color: np.ndarray | None) -> tuple[Frame, np.ndarray | None]:
        return frame, self.registration.apply(frame.depth_m, color, self.size, self.color_size)

    def facts(self) -> dict[str, Any]:
        """``extra`` facts of this pass: colour frame, point-cloud source and axes, recovery."""
        out = self.registration.extra(self.color_size is not None)
        if self.streams.depth.msgtype == POINTCLOUD2:
            out["depth_transport"] = "pointcloud2"
            out["depth_units_m"], out["depth_units_from"] = None, "metres"
            static = self.registration.static
            out["cloud_axes"] = static.cloud_axes if static is not None else None
            if self.opts.intrinsics is None and static is not None and static.intrinsics_from:
                out["intrinsics_from"] = static.intrinsics_from
        if self.rec.recovered:
            out["recovered"] = True
            out["frames_recovered"] = self.streams.depth.count
        return out

    def notes(self) -> list[str]:
        """Lines for the ingest summary: which frame colour and depth are in, cloud axes, recovery."""
        recovered = [f"recovered: {self.streams.depth.count} depth messages read"] if self.rec.recovered else []
        static = self.registration.static
        axes = static.cloud_axes if static is not None and self.streams.depth.msgtype == POINTCLOUD2 else None
        cloud = [f"point cloud in {AXES_WORDS[axes]}"] if axes else []
        return self.registration.notes(self.color_size is not None) + cloud + recovered

    def attributes(self) -> dict[str, Any]:
        """Shard attributes beside ``intrinsics``: ``color_intrinsics``, ``extrinsics``."""
        return self.registration.attributes(self.size, self.color_size)

    @staticmethod
    def _pop(
        pending: deque[Frame], cache: dict[int, np.ndarray], last_use: dict[int, int], hw: tuple[int, int]
    ) -> tuple[Frame, np.ndarray | None]:
        frame = pending.popleft()
        if frame.color_index is None:
            return frame, np.zeros((*hw, 3), np.uint8) if last_use else None
        color = cache.get(frame.color_index)
        if last_use.get(frame.color_index) == frame.index:
            cache.pop(frame.color_index, None)
        return frame, color if color is not None else np.zeros((*hw, 3), np.uint8)

    def _bad_depth(self, i: int, raw: bytes | memoryview, log_ns: int, why: str) -> None:
        """A depth message that cannot become a frame: fatal with ``--bad-frames fail``, else recorded."""
        if self.opts.bad_frames == "fail":
            raise IngestError(f"{self.path}: {self.streams.depth.topic} frame {i}: {why}")
        try:
            stamp = stamp_or_log_time(dec.parse_stamp(raw, self.rec.serialization), log_ns)
        except dec.DecodeError:
            stamp = log_ns
        self.skipped.append((i, stamp, why))

    def _depth(self, i: int, raw: bytes | memoryview, log_ns: int, units: float, color: int | None) -> Frame | None:
        try:
            msgtype = self.streams.depth.msgtype
            if msgtype == POINTCLOUD2:
                static = self.registration.static
                axes = static.cloud_axes if static is not None else None
                stamp, arr, encoding, frame_units = decode_cloud(self.rec, raw, axes)
            else:
                stamp, arr, encoding, frame_units = decode_depth(raw, msgtype, self.rec.serialization)
        except dec.DecodeError as exc:
            self._bad_depth(i, raw, log_ns, str(exc))
            return None
        size = (int(arr.shape[0]), int(arr.shape[1]))
        if self.size is None:
            self.size, self.encoding = size, encoding
        elif size != self.size:
            why = f"{size[1]}x{size[0]}, earlier frames {self.size[1]}x{self.size[0]} (size changes mid-recording)"
            self._bad_depth(i, raw, log_ns, why)
            return None
        fitted = fit_depth(only_readings(arr), self.hw, fit=self.opts.fit)  # saturation is no reading
        if arr.dtype == np.uint16:
            per_frame = self.opts.depth_units_m is None and frame_units is not None and frame_units > 0
            u = frame_units if per_frame and frame_units is not None else units
            self.units_seen.add(round(u, 12))
            depth_m = np.multiply(fitted, np.float32(u), dtype=np.float32)
        else:
            depth_m = fitted.astype(np.float32, copy=False)
        return Frame(i, stamp_or_log_time(stamp, log_ns), depth_m, color)

    def _color(self, j: int, raw: bytes | memoryview) -> np.ndarray:
        assert self.streams.color is not None
        try:
            rgb = decode_color(raw, self.streams.color.msgtype, self.rec.serialization)
        except dec.DecodeError as exc:
            return self._bad_color(j, str(exc))
        size = (int(rgb.shape[0]), int(rgb.shape[1]))
        if self.color_size is None:
            self.color_size = size
        elif size != self.color_size:
            why = f"{size[1]}x{size[0]}, earlier frames {self.color_size[1]}x{self.color_size[0]}"
            return self._bad_color(j, f"{why} (size changes mid-recording)")
        return self.registration.prepare(rgb)

    def _bad_color(self, j: int, why: str) -> np.ndarray:
        """A colour message that cannot be read: fatal with ``--bad-frames fail``, else black."""
        assert self.streams.color is not None
        if self.opts.bad_frames == "fail":
            raise IngestError(f"{self.path}: {self.streams.color.topic} frame {j}: {why}")
        self.color_skipped += 1
        return np.zeros((*self.hw, 3), np.uint8)
