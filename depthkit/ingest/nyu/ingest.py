"""``depthkit ingest nyu``: the NYU Depth v2 labeled set into a store, one shard per scene.

Each frame is cut to the toolbox's valid region (rows 44..470, columns 40..600) first, with
the principal point moved by the same offset, and then fitted to the store size. Depth comes
from ``rawDepths`` (default) or the in-painted ``depths``; the valid mask always comes from
the raw depth. Every distinct (class, instance) pair other than unlabeled becomes one
instance id 1..K of its frame, with its class name as label and a measured width. The
labeled set has no times, so ``timestamp_ns`` holds the frame's 0-based index in the file.
Shards are idempotent by the file's sha256 and the frame range (and depth kind and fit).

Shard attrs ``extra``: ``frames``, ``depth``, ``fit`` (the idempotency facts), ``scene``,
``scene_type``, ``file_index`` (the file's 0-based index of each shard frame),
``valid_region``, and with a splits file ``official_split`` = ``{"train": [...], "test": [...]}``
(shard frame indices; a frame in neither list is in neither split) and ``splits_sha256``.
If a file turns out bad part way, the shards this run committed are removed again.

Each scene is one unit (`NyuScene`, `ingest_scene`): here one after another, or with
``workers``/``scheduler`` as Dask tasks (`depthkit.cluster`) that read their frames from the
file (a path every worker can read) and commit their shard where they run.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from depthkit.errors import DepthkitError
from depthkit.geometry import Fit, Intrinsics, fit_frame, fit_intrinsics
from depthkit.ingest.common import FAR_MODES, Far, apply_far, valid_depth
from depthkit.ingest.errors import IngestError
from depthkit.ingest.nyu.mat import VALID_COLS, VALID_ROWS, LabeledFile, RawFrame, parse_frames, read_splits
from depthkit.label.width import measure_width_m
from depthkit.progress import make_progress
from depthkit.store import ShardWriter, Source, Store, StoreMeta, create_store, writable_store
from depthkit.store.ids import config_sha256, file_sha256, named_shard_id, require_distinct_ids

__all__ = ["NYU_INTRINSICS", "DepthKind", "NyuIngestResult", "NyuScene", "ingest_nyu", "ingest_scene", "prepare_frame"]

# RGB camera of the labeled set (the depth is registered to it), full 480x640 frame.
NYU_INTRINSICS = Intrinsics(fx=518.8579, fy=519.4696, cx=325.5824, cy=253.7362)
DepthKind = Literal["raw", "filled"]


def _region_intrinsics() -> Intrinsics:
    """Intrinsics of the valid region cut out of the full frame."""
    i = NYU_INTRINSICS
    return Intrinsics(i.fx, i.fy, i.cx - VALID_COLS[0], i.cy - VALID_ROWS[0])


@dataclass(frozen=True)
class PreparedFrame:
    depth_m: np.ndarray
    valid: np.ndarray
    instances: np.ndarray
    color: np.ndarray
    intrinsics: Intrinsics
    objects: list[tuple[int, int, float, str]]  # (instance, pixels, width_m, label)


def prepare_frame(
    raw: RawFrame, class_names: list[str], out_hw: tuple[int, int], *, depth: DepthKind = "raw", fit: Fit = "crop"
) -> PreparedFrame:
    """Cut to the valid region, derive instance ids, fit to `out_hw` and measure the objects."""
    (r0, r1), (c0, c1) = VALID_ROWS, VALID_COLS
    region = (slice(r0, r1), slice(c0, c1))
    raw_depth = raw.depth_raw[region]
    values = raw_depth if depth == "raw" else raw.depth_filled[region]
    valid = valid_depth(raw_depth)
    labels = raw.labels[region].astype(np.uint32)
    keys = (labels << np.uint32(16)) | raw.instances[region].astype(np.uint32)
    uniq = np.unique(keys)
    pairs = uniq[uniq >= (1 << 16)]
    if pairs.size > np.iinfo(np.uint16).max:
        raise IngestError(f"{pairs.size} objects, more than uint16 instance ids can hold")
    ids = np.where(labels > 0, np.searchsorted(pairs, keys) + 1, 0).astype(np.uint16)
    color = raw.color[region]
    fitted = fit_frame(values, _region_intrinsics(), out_hw, valid=valid, instances=ids, color=color, fit=fit)
    assert fitted.instances is not None and fitted.color is not None
    counts = np.bincount(fitted.instances.ravel(), minlength=pairs.size + 1)
    objects = []
    for k in np.flatnonzero(counts[1:]) + 1:
        pair = int(pairs[k - 1])
        width = measure_width_m(fitted.instances == k, fitted.depth_m, fitted.intrinsics.fx)
        objects.append((int(k), int(counts[k]), width, class_names[(pair >> 16) - 1]))
    return PreparedFrame(fitted.depth_m, fitted.valid, fitted.instances, fitted.color, fitted.intrinsics, objects)


@dataclass
class NyuIngestResult:
    written: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    frames: int = 0  # frames written in this run
    scenes: int = 0


@dataclass(frozen=True)
class NyuScene:
    """One scene of a labeled file: the frames that make its shard, and how to store them."""

    store: str
    mat: Path
    sha256: str
    scene: str
    shard_id: str
    indices: tuple[int, ...]
    extra: dict[str, Any]
    intrinsics: Intrinsics
    meta: StoreMeta
    depth: DepthKind = "raw"
    fit: Fit = "crop"
    far: Far = "clip"
    replace: bool = False
    storage_options: dict[str, Any] | None = field(default=None, compare=False)


def _write_scene(st: Store, src: LabeledFile, task: NyuScene, on_frame: Callable[[], None] | None = None) -> int:
    """Commit one scene's shard from the open file; its frames."""
    src_hw = (VALID_ROWS[1] - VALID_ROWS[0], VALID_COLS[1] - VALID_COLS[0])
    out_hw = (st.meta.height, st.meta.width)
    writer = ShardWriter(
        st,
        task.shard_id,
        source=Source("nyu", str(task.mat.resolve()), task.sha256),
        sequence=task.scene,
        intrinsics=task.intrinsics,
        with_color=True,
        replace=task.replace,
        extra=task.extra,
        geometry={"source_size": list(src_hw), "fit": task.fit, "resample": "mindepth", "far": task.far},
    )
    with writer:
        for i in task.indices:
            raw = src.frame(i)
            try:
                f = prepare_frame(raw, src.class_names, out_hw, depth=task.depth, fit=task.fit)
            except DepthkitError as exc:
                raise IngestError(f"{task.mat}: frame {i}: {exc}") from None
            depth_m = apply_far(f.depth_m, st.meta.max_depth_m, task.far)
            j = writer.append(depth_m, timestamp_ns=i, valid=f.valid, instances=f.instances, color=f.color)
            for inst, pixels, width, label in f.objects:
                writer.add_object(j, inst, pixels=pixels, width_m=width, thin=False, label=label)
            if on_frame is not None:
                on_frame()
        writer.commit()
    return len(task.indices)


def ingest_scene(task: NyuScene) -> dict[str, Any]:
    """One scene as a task: the file opened and the shard committed where it runs."""
    st = writable_store(task.store, task.meta, task.storage_options)
    with LabeledFile(task.mat) as src:
        return {"shard": task.shard_id, "frames": _write_scene(st, src, task)}


def _scene_plan(scenes: list[str], start: int, stop: int) -> dict[str, list[int]]:
    plan: dict[str, list[int]] = {}
    for i in range(start, stop):
        plan.setdefault(scenes[i], []).append(i)
    return plan


def ingest_nyu(
    store: Store | str | os.PathLike[str],
    mat: str | os.PathLike[str],
    *,
    splits: str | os.PathLike[str] | None = None,
    depth: DepthKind = "raw",
    fit: Fit = "crop",
    frames: str | None = None,
    replace: bool = False,
    far: Far = "clip",
    storage_options: dict[str, Any] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
) -> NyuIngestResult:
    """Ingest `mat` (``nyu_depth_v2_labeled.mat``) into `store`; on a bad file nothing is left behind.

    With `workers` or `scheduler` each scene is a Dask task (`depthkit.cluster`); a scene that
    fails still undoes the whole file, once the others have finished."""
    if depth not in ("raw", "filled"):
        raise IngestError(f"{mat}: depth must be 'raw' or 'filled', got {depth!r}")
    if fit not in ("crop", "stretch"):
        raise IngestError(f"{mat}: fit must be 'crop' or 'stretch', got {fit!r}")
    if far not in FAR_MODES:
        raise IngestError(f"{mat}: far must be 'clip' or 'invalid', got {far!r}")
    mat_path = Path(mat)
    splits_path = Path(splits) if splits is not None else None
    with LabeledFile(mat_path) as src:
        start, stop = parse_frames(frames, src.n_frames, mat_path)
        split = read_splits(splits_path, src.n_frames) if splits_path is not None else None
        frame_range = f"{start}:{stop}"
        sha = file_sha256(mat_path)
        st = store if isinstance(store, Store) else create_store(store, exist_ok=True, storage_options=storage_options)
        st.require_writable()
        facts: dict[str, Any] = {"frames": frame_range, "depth": depth, "fit": fit, "far": far}
        run_hash = config_sha256({"sha256": sha, **facts})
        # a scene already in the store keeps its shard id (ids made before the scene-name hash too)
        existing = {st.shard(sid).sequence: sid for sid in st.find_source(sha, **facts)}
        plan = _scene_plan(src.scenes, start, stop)
        result = NyuIngestResult(scenes=len(plan))
        ids = {scene: existing.get(scene) or named_shard_id("nyu", scene, run_hash) for scene in plan}
        require_distinct_ids(list(ids.items()), str(mat_path))
        todo = {}
        for scene, idx in plan.items():
            if scene in existing and not replace:
                result.skipped.append(ids[scene])
            else:
                todo[scene] = (ids[scene], idx)
        if not todo:
            return result
        splits_sha = file_sha256(splits_path) if splits_path is not None else None
        split_sets = {name: set(members.tolist()) for name, members in split.items()} if split is not None else {}
        out_hw = (st.meta.height, st.meta.width)
        src_hw = (VALID_ROWS[1] - VALID_ROWS[0], VALID_COLS[1] - VALID_COLS[0])
        intrinsics = fit_intrinsics(_region_intrinsics(), src_hw, out_hw, fit)
        tasks = []
        for scene, (sid, idx) in todo.items():
            extra: dict[str, Any] = {
                **facts,
                "scene": scene,
                "file_index": idx,
                "valid_region": {"rows": list(VALID_ROWS), "cols": list(VALID_COLS)},
            }
            if src.scene_types is not None:
                extra["scene_type"] = src.scene_types[idx[0]]
            if split is not None:
                extra["official_split"] = {
                    name: [j for j, i in enumerate(idx) if i in members] for name, members in split_sets.items()
                }
                extra["splits_sha256"] = splits_sha
            tasks.append(
                NyuScene(
                    st.path,
                    mat_path.resolve(),
                    sha,
                    scene,
                    sid,
                    tuple(idx),
                    extra,
                    intrinsics,
                    st.meta,
                    depth,
                    fit,
                    far,
                    replace,
                    storage_options,
                )
            )
        try:
            if workers is not None or scheduler is not None:
                _on_dask(st, tasks, result, workers, scheduler)
            else:
                _here(st, src, tasks, result, mat_path)
        except DepthkitError:  # all or nothing
            for sid in result.written:
                st.remove_shard(sid)
            if st is not store:  # a store this run created goes too, unless another writer uses it
                st.discard_if_unused()
            raise
    return result


def _here(st: Store, src: LabeledFile, tasks: list[NyuScene], result: NyuIngestResult, mat_path: Path) -> None:
    t0 = time.perf_counter()
    with make_progress() as progress:
        bar = progress.add_task(f"nyu {mat_path.name}", total=sum(len(t.indices) for t in tasks), rate="")

        def step() -> None:
            result.frames += 1
            rate = result.frames / max(time.perf_counter() - t0, 1e-9)
            progress.update(bar, advance=1, rate=f"{rate:.1f} frames/s")

        for task in tasks:
            progress.update(bar, description=f"nyu {task.scene}")
            _write_scene(st, src, task, step)
            result.written.append(task.shard_id)


def _on_dask(
    st: Store, tasks: list[NyuScene], result: NyuIngestResult, workers: int | None, scheduler: str | None
) -> None:
    from depthkit.cluster import failed, run_tasks

    st.materialize()  # made here, so that the rollback of a bad file removes it again
    outcomes = run_tasks(
        ingest_scene, tasks, workers=workers, scheduler=scheduler, label=lambda t: t.scene, description="scenes"
    )
    for o in outcomes:
        if o.summary is not None:
            result.written.append(o.summary["shard"])
            result.frames += o.summary["frames"]
    bad = failed(outcomes)
    if bad:
        raise IngestError(f"scene {bad[0].label}: {bad[0].error}")
