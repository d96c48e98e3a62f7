"""Ingesting ROS and librealsense recordings: one shard per recording.

Depth frames are decoded, reduced to the store size by the closest valid depth per output
pixel (`depthkit.geometry.fit_depth`, in raw sensor units before scaling to metres) and
appended; the shard writer compresses and writes in its own thread meanwhile, so reading
and writing overlap. Invalid pixels: 0, NaN, inf, and depth beyond the store's
``max_depth_m``, which the writer marks invalid (not clipped).

Colour, where recorded, is paired with each depth frame by the nearest header stamp within
half a frame period (the depth stream's, from its StreamInfo fps or the median stamp
interval); it is fitted to the store size by the same crop/stretch rule on its own image
size. Frames without a partner get black colour; ``extra.color_paired`` counts the others.
A recording whose frames have no partner at all is stored without colour.
"""

from __future__ import annotations

import bisect
import contextlib
import queue
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from depthkit.errors import InputError
from depthkit.geometry import Fit, Intrinsics, fit_depth, fit_image, fit_intrinsics
from depthkit.ingest.common import file_sha256, shard_id_for
from depthkit.ingest.errors import IngestError
from depthkit.ingest.ros import decode as dec
from depthkit.ingest.ros.reader import Recording, open_recording, recording_paths
from depthkit.ingest.ros.topics import IMAGE, Streams, find_streams
from depthkit.store import ShardWriter, Source, Store

__all__ = ["IngestOptions", "IngestResult", "ingest_many", "ingest_recording", "parse_intrinsics"]

DEFAULT_DEPTH_UNITS_M = 0.001
T = TypeVar("T")


@dataclass(frozen=True)
class IngestOptions:
    depth_topic: str | None = None
    color_topic: str | None = None
    every: int = 1
    min_interval_s: float = 0.0
    max_frames: int | None = None
    depth_units_m: float | None = None  # overrides the recording's
    intrinsics: Intrinsics | None = None  # at the recording's resolution; overrides camera_info
    fit: Fit = "crop"
    replace: bool = False

    def check(self) -> None:
        if self.every < 1:
            raise InputError(f"--every must be >= 1, got {self.every}")
        if self.min_interval_s < 0:
            raise InputError(f"--min-interval must be >= 0, got {self.min_interval_s}")
        if self.max_frames is not None and self.max_frames < 1:
            raise InputError(f"--max-frames must be >= 1, got {self.max_frames}")
        if self.depth_units_m is not None and not self.depth_units_m > 0:
            raise InputError(f"--depth-units must be > 0, got {self.depth_units_m}")
        if self.fit not in ("crop", "stretch"):
            raise InputError(f"--fit must be crop or stretch, got {self.fit!r}")


@dataclass(frozen=True)
class IngestResult:
    path: Path
    shard_id: str
    n_frames: int
    skipped: bool
    message: str
    color_frames: int = 0


def parse_intrinsics(text: str) -> Intrinsics:
    """``"fx,fy,cx,cy"`` -> Intrinsics."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 4 or not values[0] > 0 or not values[1] > 0:
        raise InputError(f"--intrinsics must be fx,fy,cx,cy with fx, fy > 0, got {text!r}")
    return Intrinsics(*values)


@dataclass
class _Static:
    intrinsics: Intrinsics | None
    info_size: tuple[int, int] | None
    distortion_model: str | None
    distortion: list[float]
    depth_units: float | None
    fps: float | None


def _read_static(rec: Recording, streams: Streams) -> _Static:
    topics = [t for t in (streams.depth_info, streams.depth_units_topic, streams.stream_info) if t]
    out = _Static(None, None, None, [], None, None)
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
class _Plan:
    """Which depth messages (by order) become frames, and the colour message paired with each."""

    selected: list[int]
    color_of: dict[int, int] = field(default_factory=dict)  # depth order -> colour order

    @property
    def paired(self) -> int:
        return len(self.color_of)


def _stamp(topic_stamp: int, log_ns: int) -> int:
    return topic_stamp if topic_stamp > 0 else log_ns


def _select(stamps: Sequence[int], opts: IngestOptions) -> list[int]:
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


def _plan(rec: Recording, streams: Streams, opts: IngestOptions, fps: float | None) -> _Plan:
    """Frame selection and colour pairing: one pass over header stamps, where they matter."""
    if streams.color is None and not opts.min_interval_s:
        stop = streams.depth.count if opts.max_frames is None else opts.max_frames * opts.every
        return _Plan(list(range(0, min(stop, streams.depth.count), opts.every)))
    depth_stamps: list[int] = []
    color_stamps: list[int] = []
    topics = [streams.depth.topic] + ([streams.color.topic] if streams.color else [])
    for topic, log_ns, raw in rec.messages(topics):
        try:
            stamp = _stamp(dec.parse_stamp(raw, rec.serialization), log_ns)
        except dec.DecodeError as exc:
            raise IngestError(f"{rec.path}: {topic}: message without a readable header ({exc})") from None
        (depth_stamps if topic == streams.depth.topic else color_stamps).append(stamp)
    plan = _Plan(_select(depth_stamps, opts))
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


def _decode_depth(
    raw: bytes | memoryview, msgtype: str, serialization: Any
) -> tuple[int, np.ndarray, str, float | None]:
    if msgtype == IMAGE:
        img = dec.parse_image(raw, serialization)
        return img.stamp_ns, dec.depth_raw(img), img.encoding, img.depth_units
    cmsg = dec.parse_compressed(raw, serialization)
    arr, encoding = dec.decode_compressed_depth(cmsg)
    return cmsg.stamp_ns, arr, encoding, None


def _decode_color(raw: bytes | memoryview, msgtype: str, serialization: Any) -> np.ndarray:
    if msgtype == IMAGE:
        return dec.color_rgb(dec.parse_image(raw, serialization))
    return dec.decode_compressed_color(dec.parse_compressed(raw, serialization))


@dataclass
class _Frame:
    index: int
    stamp_ns: int
    depth_m: np.ndarray
    color_index: int | None


class _Ingest:
    """State of one recording's main pass."""

    def __init__(self, store: Store, path: Path, rec: Recording, streams: Streams, opts: IngestOptions) -> None:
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

    def frames(self, plan: _Plan, units: float) -> Iterator[tuple[_Frame, np.ndarray | None]]:
        """Fitted frames in order, each with its fitted colour (or None)."""
        depth_t = self.streams.depth
        color_t = self.streams.color if plan.color_of else None
        wanted = set(plan.selected)
        last_use: dict[int, int] = {}
        for i in plan.selected:
            if i in plan.color_of:
                last_use[plan.color_of[i]] = i
        cache: dict[int, np.ndarray] = {}
        pending: deque[_Frame] = deque()
        di = ci = 0
        stop = plan.selected[-1] if plan.selected else -1
        topics = [depth_t.topic] + ([color_t.topic] if color_t else [])
        for topic, log_ns, raw in self.rec.messages(topics):
            if topic == depth_t.topic:
                i, di = di, di + 1
                if i in wanted:
                    pending.append(self._depth(i, raw, log_ns, units, plan.color_of.get(i)))
            else:
                j, ci = ci, ci + 1
                if j in last_use:
                    cache[j] = self._color(j, raw)
            while pending and (pending[0].color_index is None or pending[0].color_index in cache):
                yield self._pop(pending, cache, last_use, self.hw)
            if di > stop and not pending:
                return
        while pending:
            yield self._pop(pending, cache, last_use, self.hw)

    @staticmethod
    def _pop(
        pending: deque[_Frame], cache: dict[int, np.ndarray], last_use: dict[int, int], hw: tuple[int, int]
    ) -> tuple[_Frame, np.ndarray | None]:
        frame = pending.popleft()
        if frame.color_index is None:
            return frame, np.zeros((*hw, 3), np.uint8) if last_use else None
        color = cache.get(frame.color_index)
        if last_use.get(frame.color_index) == frame.index:
            cache.pop(frame.color_index, None)
        return frame, color if color is not None else np.zeros((*hw, 3), np.uint8)

    def _depth(self, i: int, raw: bytes | memoryview, log_ns: int, units: float, color: int | None) -> _Frame:
        topic = self.streams.depth.topic
        try:
            stamp, arr, encoding, frame_units = _decode_depth(raw, self.streams.depth.msgtype, self.rec.serialization)
        except dec.DecodeError as exc:
            raise IngestError(f"{self.path}: {topic} frame {i}: {exc}") from None
        size = (int(arr.shape[0]), int(arr.shape[1]))
        if self.size is None:
            self.size, self.encoding = size, encoding
        elif size != self.size:
            raise IngestError(
                f"{self.path}: {topic} frame {i} is {size[1]}x{size[0]}, earlier frames are "
                f"{self.size[1]}x{self.size[0]} (size changes mid-recording)"
            )
        fitted = fit_depth(arr, self.hw, fit=self.opts.fit)
        if arr.dtype == np.uint16:
            per_frame = self.opts.depth_units_m is None and frame_units is not None and frame_units > 0
            u = frame_units if per_frame and frame_units is not None else units
            self.units_seen.add(round(u, 12))
            depth_m = np.multiply(fitted, np.float32(u), dtype=np.float32)
        else:
            depth_m = fitted.astype(np.float32, copy=False)
        return _Frame(i, _stamp(stamp, log_ns), depth_m, color)

    def _color(self, j: int, raw: bytes | memoryview) -> np.ndarray:
        assert self.streams.color is not None
        try:
            rgb = _decode_color(raw, self.streams.color.msgtype, self.rec.serialization)
        except dec.DecodeError as exc:
            raise IngestError(f"{self.path}: {self.streams.color.topic} frame {j}: {exc}") from None
        size = (int(rgb.shape[0]), int(rgb.shape[1]))
        if self.color_size is None:
            self.color_size = size
        elif size != self.color_size:
            raise IngestError(
                f"{self.path}: {self.streams.color.topic} frame {j} is {size[1]}x{size[0]}, earlier frames are "
                f"{self.color_size[1]}x{self.color_size[0]} (size changes mid-recording)"
            )
        return np.ascontiguousarray(fit_image(rgb, self.hw, fit=self.opts.fit))


def _source_intrinsics(
    path: Path, streams: Streams, static: _Static, opts: IngestOptions, size: tuple[int, int] | None
) -> Intrinsics:
    """Intrinsics at the recording's depth resolution: the flag's, else camera_info's (rescaled if needed)."""
    if opts.intrinsics is not None:
        return opts.intrinsics
    if static.intrinsics is None:
        where = streams.depth_info or f"camera_info beside {streams.depth.topic}"
        raise IngestError(f"{path}: no usable camera_info ({where}); give --intrinsics fx,fy,cx,cy")
    k = static.intrinsics
    info = static.info_size
    if size is not None and info is not None and info != size and min(info) > 0:
        sy, sx = size[0] / info[0], size[1] / info[1]
        k = Intrinsics(k.fx * sx, k.fy * sy, (k.cx + 0.5) * sx - 0.5, (k.cy + 0.5) * sy - 0.5)
    return k


def _storage_name(path: Path, rec: Recording) -> str:
    if path.is_dir():
        return "ros2 bag folder"
    profile = "ros1" if rec.serialization == "ros1" else "ros2"
    names = {".bag": "ros1 bag", ".db3": "ros2 sqlite3", ".mcap": f"mcap ({profile} profile)"}
    return names.get(path.suffix, path.suffix)


def _units(opts: IngestOptions, static: _Static) -> tuple[float, str]:
    if opts.depth_units_m is not None:
        return opts.depth_units_m, "flag"
    if static.depth_units is not None:
        return static.depth_units, "recording"
    return DEFAULT_DEPTH_UNITS_M, "default"


def _extra(
    path: Path, rec: Recording, streams: Streams, static: _Static, opts: IngestOptions, plan: _Plan
) -> dict[str, Any]:
    """The shard's ``extra`` facts known before the main pass; `_late_extra` adds the rest."""
    units, units_from = _units(opts, static)
    return {
        "storage": _storage_name(path, rec),
        "depth_topic": streams.depth.topic,
        "depth_transport": "raw" if streams.depth.msgtype == IMAGE else "compressedDepth",
        "camera_info_topic": streams.depth_info,
        "intrinsics_from": "flag" if opts.intrinsics is not None else "camera_info",
        "distortion_model": static.distortion_model,
        "distortion": static.distortion,
        "depth_units_m": units,
        "depth_units_from": units_from,
        "frames_in_recording": streams.depth.count,
        "every": opts.every,
        "min_interval_s": opts.min_interval_s,
        "max_frames": opts.max_frames,
        "fps": static.fps,
        "color_topic": streams.color.topic if streams.color else None,
        "color_frames_in_recording": streams.color.count if streams.color else 0,
        "color_paired": plan.paired,
    }


def _late_extra(extra: dict[str, Any], state: _Ingest) -> dict[str, Any]:
    """The ``extra`` facts known only after the frames were read."""
    late: dict[str, Any] = {
        "source_size": list(state.size or ()),
        "depth_encoding": state.encoding,
        "color_size": list(state.color_size) if state.color_size else None,
    }
    if state.encoding == "32FC1":
        late["depth_units_m"], late["depth_units_from"] = None, "metres"
    elif state.units_seen - {round(extra["depth_units_m"], 12)}:
        values = sorted(state.units_seen)
        late["depth_units_from"] = "frame"
        late["depth_units_m"] = values[0] if len(values) == 1 else None
        late["depth_units_per_frame"] = values
    return late


class _SourceHash:
    """The recording's sha256, computed in a thread while frames are decoded and written."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="depthkit-sha256")
        self._future: Future[str] = self._pool.submit(file_sha256, path)
        self._pool.shutdown(wait=False)

    def result(self) -> str:
        try:
            return self._future.result()
        except OSError as exc:
            raise IngestError(f"{self.path}: cannot read ({exc.strerror or exc})") from None


def _skipped(p: Path, existing: list[str]) -> IngestResult:
    msg = f"{p}: already in the store as {existing[0]} (skipped; --replace re-ingests it)"
    return IngestResult(p, existing[0], 0, True, msg)


_DONE = object()


def _prefetch(items: Iterator[T], depth: int = 8) -> Iterator[T]:
    """Run `items` in a worker thread, `depth` ahead of the consumer; errors re-raise here."""
    q: queue.Queue[Any] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: Any) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in items:
                if not put(item):
                    return
            put(_DONE)
        except BaseException as exc:  # handed to the consumer, which re-raises it
            put(exc)

    worker = threading.Thread(target=work, name="depthkit-decode", daemon=True)
    worker.start()
    try:
        while True:
            item = q.get()
            if item is _DONE:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        worker.join()
        close = getattr(items, "close", None)
        if close is not None:
            close()


class _LateSourceWriter(ShardWriter):
    """A shard writer whose source hash, and so its shard id, is bound just before commit.

    Hashing a recording costs about as much as decoding it; binding late lets the hash run
    beside decoding and writing instead of before them. The writer publishes under
    ``shard_id`` and writes its source attributes at commit, so both may change until then.
    """

    def bind_source(self, source: Source, shard_id: str) -> None:
        self._attrs["source"] = source.to_dict()
        self.shard_id = shard_id


def ingest_recording(
    store: Store,
    path: str | Path,
    options: IngestOptions | None = None,
    *,
    on_frame: Callable[[int], None] | None = None,
    on_plan: Callable[[int], None] | None = None,
) -> IngestResult:
    """Ingest one recording as one shard; a recording already in the store is skipped unless `replace`.

    `on_plan(n)` is told how many frames will be read, `on_frame(k)` after each frame appended.
    On any error nothing is left in the store. The source hash is computed while the frames
    are decoded and written, except where this path was ingested before (then it comes first).
    """
    opts = options or IngestOptions()
    opts.check()
    p = Path(path)
    if not p.exists():
        raise IngestError(f"{p}: no such file or folder")
    uri = str(p.resolve())
    source_hash = _SourceHash(p)
    if opts.replace or any(sh.attrs["source"]["uri"] == uri for sh in store.shards()):
        existing = store.find_source(source_hash.result())
        if existing and not opts.replace:
            return _skipped(p, existing)
    with open_recording(p) as rec:
        if not rec.topics or all(t.count == 0 for t in rec.topics.values()):
            raise IngestError(f"{p}: recording is empty (no messages)")
        streams = find_streams(rec.topics, p, depth_topic=opts.depth_topic, color_topic=opts.color_topic)
        if streams.depth.count == 0:
            raise IngestError(f"{p}: depth topic {streams.depth.topic} holds no frames")
        static = _read_static(rec, streams)
        _source_intrinsics(p, streams, static, opts, None)  # a missing camera_info fails before decoding
        plan = _plan(rec, streams, opts, static.fps)
        if not plan.selected:
            raise IngestError(f"{p}: no frame left to ingest from {streams.depth.topic}")
        if on_plan is not None:
            on_plan(len(plan.selected))
        name = p.name if p.is_dir() else p.stem
        extra = _extra(p, rec, streams, static, opts, plan)
        state = _Ingest(store, p, rec, streams, opts)
        n = 0
        with contextlib.ExitStack() as stack:
            writer: _LateSourceWriter | None = None
            frames = stack.enter_context(contextlib.closing(_prefetch(state.frames(plan, extra["depth_units_m"]))))
            for frame, color in frames:
                if writer is None:
                    assert state.size is not None
                    intr = _source_intrinsics(p, streams, static, opts, state.size)
                    writer = stack.enter_context(
                        _LateSourceWriter(
                            store,
                            f"{streams.kind}-pending-{uuid.uuid4().hex[:12]}",
                            source=Source(streams.kind, uri, "0" * 64),
                            sequence=name,
                            intrinsics=fit_intrinsics(intr, state.size, state.hw, opts.fit),
                            with_color=plan.paired > 0,
                            extra=extra,
                            geometry={"source_size": list(state.size), "fit": opts.fit, "resample": "mindepth"},
                        )
                    )
                writer.append(frame.depth_m, timestamp_ns=frame.stamp_ns, color=color)
                n += 1
                if on_frame is not None:
                    on_frame(n)
            if writer is None:
                raise IngestError(f"{p}: no frame could be read from {streams.depth.topic}")
            sha = source_hash.result()
            existing = store.find_source(sha)
            if existing and not opts.replace:
                writer.abort()
                return _skipped(p, existing)
            writer.replace = opts.replace
            writer.bind_source(Source(streams.kind, uri, sha), shard_id_for(streams.kind, name, sha))
            writer.set_extra(**_late_extra(extra, state))
            shard_id = writer.commit()
    for old in existing:
        if old != shard_id:
            store.remove_shard(old)
    colour = f", {plan.paired} with colour" if streams.color else ""
    return IngestResult(p, shard_id, n, False, f"{p}: {n} frames{colour} -> {shard_id}", plan.paired)


class _Bars:
    """One progress bar per recording plus a total, with a frames/s rate."""

    def __init__(self, progress: Any) -> None:
        self.progress = progress
        self.total = progress.add_task("total", total=None, rate="")
        self.task: Any = None
        self.start = 0.0
        self.planned_total = 0

    def begin(self, name: str) -> None:
        self.task = self.progress.add_task(name, total=None, rate="")

    def planned(self, n: int) -> None:
        self.start = time.perf_counter()
        self.progress.update(self.task, total=n)
        self.planned_total += n
        self.progress.update(self.total, total=self.planned_total)

    def advanced(self, k: int) -> None:
        dt = time.perf_counter() - self.start
        self.progress.update(self.task, completed=k, rate=f"{k / dt:.0f} frames/s" if dt > 0 else "")
        self.progress.advance(self.total)


def ingest_many(
    store: Store,
    paths: Sequence[str | Path],
    options: IngestOptions | None = None,
    *,
    say: Callable[[str], None] = print,
) -> list[IngestResult]:
    """Ingest several recordings (folders of .bag files expand), one progress bar each and a total."""
    from depthkit.progress import make_progress

    opts = options or IngestOptions()
    opts.check()
    recordings: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise IngestError(f"{p}: no such file or folder")
        recordings.extend(recording_paths(p))
    results: list[IngestResult] = []
    with make_progress() as progress:
        bars = _Bars(progress)
        for p in recordings:
            bars.begin(p.name)
            result = ingest_recording(store, p, opts, on_frame=bars.advanced, on_plan=bars.planned)
            if result.skipped:
                progress.update(bars.task, total=1, completed=1, rate="skipped")
            results.append(result)
            say(result.message)
    return results
