"""Ingesting ROS and librealsense recordings: one shard per recording.

Depth frames are read, decoded and reduced to the store size by the closest valid depth per
output pixel (`depthkit.geometry.fit_depth`, in raw sensor units before scaling to metres)
in one worker thread; the shard writer quantises them and compresses and writes in another,
and the recording's sha256 is computed in a third, so an ingest runs at the pace of its
slowest stage. Invalid pixels: 0, NaN, inf and the largest raw value (65535 in 16UC1, the
sensor's saturation; `depthkit.ingest.common.valid_depth` is the rule). Depth beyond the
store's ``max_depth_m`` is clipped to it and valid (``far="clip"``, the default, as the
authors did) or marked invalid by the writer (``far="invalid"``);
`depthkit.ingest.common.apply_far` is the rule.

Colour, where recorded, is paired with each depth frame by the nearest header stamp within
half a frame period (the depth stream's, from its StreamInfo fps or the median stamp
interval); it is fitted to the store size by the same crop/stretch rule on its own image
size. Frames without a partner get black colour; ``extra.color_paired`` counts the others.
A recording whose frames have no partner at all is stored without colour.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from depthkit.errors import ShardExistsError
from depthkit.geometry import Intrinsics, fit_intrinsics
from depthkit.ingest.common import apply_far
from depthkit.ingest.errors import IngestError
from depthkit.ingest.ros.frames import FramePass
from depthkit.ingest.ros.options import DEFAULT_DEPTH_UNITS_M, IngestOptions, IngestResult, parse_intrinsics
from depthkit.ingest.ros.pipeline import SourceHash, prefetch
from depthkit.ingest.ros.plan import Plan, Static, plan_frames, read_static
from depthkit.ingest.ros.reader import Recording, open_recording
from depthkit.ingest.ros.topics import IMAGE, Streams, find_streams, has_depth_stream
from depthkit.store import ShardWriter, Source, Store
from depthkit.store.ids import shard_id_for

__all__ = ["IngestOptions", "IngestResult", "ingest_recording", "parse_intrinsics"]


def _source_intrinsics(
    path: Path, streams: Streams, static: Static, opts: IngestOptions, size: tuple[int, int] | None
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


def _units(opts: IngestOptions, static: Static) -> tuple[float, str]:
    if opts.depth_units_m is not None:
        return opts.depth_units_m, "flag"
    if static.depth_units is not None:
        return static.depth_units, "recording"
    return DEFAULT_DEPTH_UNITS_M, "default"


def _extra(
    path: Path, rec: Recording, streams: Streams, static: Static, opts: IngestOptions, plan: Plan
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


def _lost_depth(state: FramePass) -> list[int]:
    """Log times of the depth messages in damaged chunks (left out with the chunk)."""
    return sorted(t for d in state.rec.damaged for t in d.lost.get(state.streams.depth.topic, ()))


def _check_damaged(p: Path, rec: Recording, opts: IngestOptions) -> None:
    """A damaged chunk is fatal only with ``--bad-frames fail`` and without ``--recover``."""
    if rec.damaged and opts.bad_frames == "fail" and not opts.recover:
        d = rec.damaged[0]
        raise IngestError(
            f"{p}: damaged chunk at {d.span()} ({d.what()}; {d.why}); "
            "--recover or --bad-frames skip leaves it out and keeps the rest"
        )


def _late_extra(extra: dict[str, Any], state: FramePass) -> dict[str, Any]:
    """The ``extra`` facts known only after the frames were read."""
    late: dict[str, Any] = {
        "source_size": list(state.size or ()),
        "depth_encoding": state.encoding,
        "color_size": list(state.color_size) if state.color_size else None,
    }
    lost = _lost_depth(state)
    if state.skipped or lost:  # --bad-frames skip: which messages were left out, and why
        late["skipped"] = sorted([stamp for _, stamp, _ in state.skipped] + lost)
        late["skipped_frames"] = len(state.skipped) + len(lost)
        reasons = {why for _, _, why in state.skipped} | ({"in a damaged chunk"} if lost else set())
        late["skipped_reasons"] = sorted(reasons)[:10]
    if state.rec.damaged:  # the stretches of the recording that could not be read
        late["skipped_spans"] = [
            {"start_ns": d.start_ns, "end_ns": d.end_ns, "messages": dict(d.held), "why": d.why}
            for d in state.rec.damaged
        ]
    if state.color_skipped:
        late["color_skipped"] = state.color_skipped
    if state.encoding == "32FC1":
        late["depth_units_m"], late["depth_units_from"] = None, "metres"
    elif state.units_seen - {round(extra["depth_units_m"], 12)}:
        values = sorted(state.units_seen)
        late["depth_units_from"] = "frame"
        late["depth_units_m"] = values[0] if len(values) == 1 else None
        late["depth_units_per_frame"] = values
    return late


def _why_none(state: FramePass) -> str:
    if not state.skipped:
        return ""
    i, _, why = state.skipped[0]
    return f": all {len(state.skipped)} frame(s) bad (frame {i}: {why})"


def _skipped(p: Path, existing: list[str]) -> IngestResult:
    msg = f"{p}: already in the store as {existing[0]} (skipped; --replace re-ingests it)"
    return IngestResult(p, existing[0], 0, True, msg)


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
    source_hash: SourceHash | None = None
    if opts.replace or any(sh.attrs["source"]["uri"] == uri for sh in store.shards()):
        source_hash = SourceHash(p)
        existing = store.find_source(source_hash.result())
        if existing and not opts.replace:
            return _skipped(p, existing)
    with open_recording(p, recover=opts.recover) as rec:
        if not rec.topics or all(t.count == 0 for t in rec.topics.values()):
            raise IngestError(f"{p}: recording is empty (no messages)")
        if rec.recovered and opts.depth_topic is None and not has_depth_stream(rec.topics):
            held = ", ".join(sorted(t for t, info in rec.topics.items() if info.count > 0)) or "no message"
            raise IngestError(f"{p}: cut before its first depth message (what is left holds {held})")
        streams = find_streams(rec.topics, p, depth_topic=opts.depth_topic, color_topic=opts.color_topic)
        if streams.depth.count == 0:
            raise IngestError(f"{p}: depth topic {streams.depth.topic} holds no frames")
        static = read_static(rec, streams)
        _source_intrinsics(p, streams, static, opts, None)  # a missing camera_info fails before decoding
        plan = plan_frames(rec, streams, opts, static.fps)
        _check_damaged(p, rec, opts)
        if not plan.selected:
            raise IngestError(f"{p}: no frame left to ingest from {streams.depth.topic}")
        if on_plan is not None:
            on_plan(len(plan.selected))
        if source_hash is None:  # started once the recording proved readable
            source_hash = SourceHash(p)
        name = p.name if p.is_dir() else p.stem
        extra = _extra(p, rec, streams, static, opts, plan)
        state = FramePass(store, p, rec, streams, opts, static)
        n = 0
        with contextlib.ExitStack() as stack:
            writer: ShardWriter | None = None
            frames = stack.enter_context(contextlib.closing(prefetch(state.frames(plan, extra["depth_units_m"]))))
            for frame, color in frames:
                if writer is None:
                    assert state.size is not None
                    intr = _source_intrinsics(p, streams, static, opts, state.size)
                    writer = ShardWriter(
                        store,
                        f"{streams.kind}-pending",  # the id comes with the hash; staging is unique
                        source=Source(streams.kind, uri, "0" * 64),
                        sequence=name,
                        intrinsics=fit_intrinsics(intr, state.size, state.hw, opts.fit),
                        with_color=plan.paired > 0,
                        extra=extra,
                        geometry={
                            "source_size": list(state.size),
                            "fit": opts.fit,
                            "resample": "mindepth",
                            "far": opts.far,
                        },
                    )
                    stack.enter_context(writer)
                depth_m = apply_far(frame.depth_m, store.meta.max_depth_m, opts.far)
                writer.append(depth_m, timestamp_ns=frame.stamp_ns, color=color)
                n += 1
                if on_frame is not None:
                    on_frame(n)
            _check_damaged(p, rec, opts)
            if writer is None:
                raise IngestError(f"{p}: no frame could be read from {streams.depth.topic}{_why_none(state)}")
            sha = source_hash.result()
            existing = store.find_source(sha)
            if existing and not opts.replace:
                writer.abort()
                return _skipped(p, existing)
            writer.replace = opts.replace
            writer.set_source(Source(streams.kind, uri, sha), shard_id_for(streams.kind, name, sha))
            writer.set_extra(**_late_extra(extra, state))
            writer.set_extra(**state.facts())
            writer.set_attributes(**state.attributes())
            target = shard_id_for(streams.kind, name, sha)
            try:
                shard_id = writer.commit()
            except ShardExistsError:  # another process committed this recording first: it is in the store
                msg = f"{p}: already in the store as {target} (committed by another process meanwhile; skipped)"
                return IngestResult(p, target, 0, True, msg)
    for old in existing:
        if old != shard_id:
            store.remove_shard(old)
    colour = f", {plan.paired} with colour" if streams.color else ""
    n_bad = len(state.skipped) + len(_lost_depth(state))
    bad = f", {n_bad} bad frame(s) skipped" if n_bad else ""
    spans = [f"damaged chunk left out: {d.span()} ({d.what()})" for d in rec.damaged]
    notes = " (" + "; ".join(state.notes() + spans) + ")" if state.notes() or spans else ""
    message = f"{p}: {n} frames{colour}{bad} -> {shard_id}{notes}"
    return IngestResult(p, shard_id, n, False, message, plan.paired, n_bad)
