"""Deciding which instances are thin, and proposing thin structures on unlabeled frames.

`label_auto` sets ``objects/thin`` from each instance's cross-section: simulated objects keep
the true cross-section their simulator wrote into ``width_m``; every other source (NYU, real
recordings) gets ``width_m`` measured from the mask and depth (`measure_width_m`). Pixels
without depth or beyond the sensor range count for nothing: the paper does not label objects
beyond range, and the store already clears instance ids where depth is invalid.

`propose` looks for thin structures in frames that have no ground-truth labels, from depth
alone (any source: a real recording has none, a simulated frame none once its labels are
withheld): depth-continuous regions (connected components of pixels not on the far side of
a depth jump), at least `min_pixels` large and narrower than the threshold. They are written
as instances whose objects row has label ``proposed`` and ``thin`` false, so nothing that
reads ``thin`` mistakes them for ground truth; the loss weights use them only when asked
(`shard_weights(..., include_proposals=True)`). Running it again replaces earlier proposals.

Both work shard by shard (`label_shard`, `propose_shard`); `LabelTask` and `label_one` make
one shard a Dask task (`depthkit.cluster`) that rewrites it where it runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage

from depthkit.label.candidates import DEFAULT_MAX_WIDTH_M, thin_candidates
from depthkit.label.errors import LabelError
from depthkit.label.rewrite import rewrite_labels
from depthkit.label.weights import PROPOSED_LABEL, is_proposal
from depthkit.label.width import measure_width_m
from depthkit.store.shard import Shard
from depthkit.store.store import Store, open_store

__all__ = [
    "DEFAULT_MAX_WIDTH_M",
    "TRUE_WIDTH_KINDS",
    "LabelReport",
    "LabelTask",
    "label_auto",
    "label_one",
    "label_shard",
    "label_tasks",
    "propose",
    "propose_shard",
    "thin_candidates",
]

TRUE_WIDTH_KINDS = ("sim",)  # sources whose objects/width_m is the true cross-section


@dataclass
class LabelReport:
    """What a labeling pass did, per shard id."""

    shards: dict[str, dict[str, int]] = field(default_factory=dict)

    def total(self, key: str) -> int:
        return sum(s.get(key, 0) for s in self.shards.values())


def _check_threshold(max_width_m: float) -> None:
    if not np.isfinite(max_width_m) or max_width_m <= 0:
        raise LabelError(f"--max-width-m must be a positive number of metres, got {max_width_m}")


def _shard_ids(store: Store, shard_id: str | None) -> list[str]:
    if shard_id is None:
        return store.shard_ids()
    store.shard(shard_id)  # raises StoreError naming the shard if absent
    return [shard_id]


def _frame_counts(inst: np.ndarray) -> np.ndarray:
    """(n, max_id + 1) pixel counts per frame and id."""
    n = inst.shape[0]
    n_ids = int(inst.max(initial=0)) + 1
    keys = inst.reshape(n, -1).astype(np.int64) + (np.arange(n, dtype=np.int64) * n_ids)[:, None]
    return np.bincount(keys.ravel(), minlength=n * n_ids).reshape(n, n_ids)


def _measure_rows(shard: Shard, obj: dict[str, np.ndarray], max_depth_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(pixels, width_m) of every objects row, measured from the shard's frames."""
    n_rows = len(obj["frame"])
    pixels = np.zeros(n_rows, np.int32)
    width = np.full(n_rows, np.nan, np.float32)
    measure = shard.kind not in TRUE_WIDTH_KINDS
    fx = shard.intrinsics.fx
    frame_of = obj["frame"].astype(np.int64)
    ids_of = obj["instance"].astype(np.int64)
    per = 64
    for block in range(shard.n_blocks):
        lo, hi = block * per, min((block + 1) * per, shard.n_frames)
        rows = np.nonzero((frame_of >= lo) & (frame_of < hi))[0]
        if not rows.size:
            continue
        inst = shard.read_block(["instances"], block)["instances"]
        counts = _frame_counts(inst)
        inside = ids_of[rows] < counts.shape[1]
        pixels[rows[inside]] = counts[frame_of[rows[inside]] - lo, ids_of[rows[inside]]]
        if not measure:
            continue
        unit = np.float32(shard.store.meta.depth_unit_m)
        depth = shard.read_block(["depth"], block)["depth"].astype(np.float32) * unit
        for f in np.unique(frame_of[rows]):
            boxes = ndimage.find_objects(inst[f - lo])
            for r in rows[frame_of[rows] == f]:
                k = int(ids_of[r])
                if k == 0 or k > len(boxes) or boxes[k - 1] is None:
                    continue
                ys, xs = boxes[k - 1]
                mask = inst[f - lo, ys, xs] == k
                width[r] = measure_width_m(mask, depth[f - lo, ys, xs], fx, max_depth_m=max_depth_m)
    return pixels, width


def label_shard(store: Store, sid: str, max_width_m: float = DEFAULT_MAX_WIDTH_M) -> dict[str, int]:
    """`label_auto` of one shard: its objects, thin ones and whether its table was rewritten."""
    shard = store.shard(sid)
    obj = shard.objects()
    proposal = is_proposal(obj["label"])
    pixels, measured = _measure_rows(shard, obj, store.meta.max_depth_m)
    width = obj["width_m"].astype(np.float32) if shard.kind in TRUE_WIDTH_KINDS else measured
    with np.errstate(invalid="ignore"):
        thin = (pixels > 0) & np.isfinite(width) & (width <= np.float32(max_width_m)) & ~proposal
    new = dict(obj)
    new["pixels"] = np.where(proposal, obj["pixels"], pixels).astype(np.int32)
    new["width_m"] = np.where(proposal, obj["width_m"], width).astype(np.float32)
    new["thin"] = np.where(proposal, obj["thin"].astype(bool), thin)
    changed = any(
        not np.array_equal(np.asarray(new[c]), np.asarray(obj[c]), equal_nan=c == "width_m")
        for c in ("pixels", "width_m", "thin")
    ) or bool(shard.attrs.get("labeled", False)) != bool(new["thin"].any())
    if changed:
        rewrite_labels(store, sid, objects=new)
    return {"objects": len(obj["frame"]), "thin": int(new["thin"].sum()), "rewritten": int(changed)}


def label_auto(
    store: Store,
    max_width_m: float = DEFAULT_MAX_WIDTH_M,
    shard_id: str | None = None,
    *,
    on_shard: Callable[[str], None] | None = None,
) -> LabelReport:
    """Set ``thin`` (and ``pixels``, and ``width_m`` for measured sources) of existing objects.

    An instance is thin when it has pixels within range and a cross-section of at most
    `max_width_m`. Proposal rows are left as they are. Shards whose table does not change
    are not rewritten.
    """
    _check_threshold(max_width_m)
    store.require_writable()
    report = LabelReport()
    for sid in _shard_ids(store, shard_id):
        report.shards[sid] = label_shard(store, sid, max_width_m)
        if on_shard is not None:
            on_shard(sid)
    return report


def propose(
    store: Store,
    max_width_m: float = DEFAULT_MAX_WIDTH_M,
    shard_id: str | None = None,
    *,
    min_pixels: int = 40,
    on_shard: Callable[[str], None] | None = None,
) -> LabelReport:
    """Write thin-structure proposals into the frames that have no ground-truth objects.

    Every shard is searched, frame by frame: simulated and NYU frames come labelled and are
    skipped, unless their labels were withheld (an experiment's unlabelled share). Earlier
    proposals are replaced; ground-truth instances and rows are never touched. Frames are
    read 64 at a time, and only the proposals' pixels are kept in memory.
    """
    _check_threshold(max_width_m)
    if min_pixels < 1:
        raise LabelError(f"--min-pixels must be at least 1, got {min_pixels}")
    store.require_writable()
    report = LabelReport()
    for sid in _shard_ids(store, shard_id):
        report.shards[sid] = propose_shard(store, sid, max_width_m, min_pixels)
        if on_shard is not None:  # every shard, searched or not: a progress bar counts them all
            on_shard(sid)
    return report


def propose_shard(
    store: Store, sid: str, max_width_m: float = DEFAULT_MAX_WIDTH_M, min_pixels: int = 40
) -> dict[str, int]:
    """`propose` on one shard: its unlabeled frames and proposals."""
    shard = store.shard(sid)
    found = _find_proposals(shard, max_width_m, min_pixels)
    obj = shard.objects()
    proposal = is_proposal(obj["label"])
    if found or proposal.any():
        _write_proposals(store, shard, obj, proposal, found)
    n_unlabeled = shard.n_frames - int(np.unique(obj["frame"][~proposal]).size)
    return {"frames": n_unlabeled, "proposals": sum(len(w) for _, _, w in found.values())}


@dataclass(frozen=True)
class LabelTask:
    """One shard to label (and, with `propose`, to search for proposals) wherever it runs."""

    store: str
    shard_id: str
    max_width_m: float = DEFAULT_MAX_WIDTH_M
    propose: bool = False
    min_pixels: int = 40
    storage_options: dict[str, Any] | None = field(default=None, compare=False)


def label_tasks(
    store: Store,
    max_width_m: float = DEFAULT_MAX_WIDTH_M,
    shard_id: str | None = None,
    *,
    propose: bool = False,
    min_pixels: int = 40,
    storage_options: dict[str, Any] | None = None,
) -> list[LabelTask]:
    """One checked task per shard of `store` (or only `shard_id`)."""
    _check_threshold(max_width_m)
    if propose and min_pixels < 1:
        raise LabelError(f"--min-pixels must be at least 1, got {min_pixels}")
    store.require_writable()
    return [
        LabelTask(store.path, sid, max_width_m, propose, min_pixels, storage_options)
        for sid in _shard_ids(store, shard_id)
    ]


def label_one(task: LabelTask) -> dict[str, int]:
    """One shard as a task: `label_shard`, then `propose_shard` if asked; the counts of both."""
    store = open_store(task.store, "a", task.storage_options)
    counts = label_shard(store, task.shard_id, task.max_width_m)
    if task.propose:
        counts |= propose_shard(store, task.shard_id, task.max_width_m, task.min_pixels)
    return counts


# frame -> (flat pixel indices, candidate number 1..n at each, widths_m of the n candidates)
_Found = dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]


def _find_proposals(shard: Shard, max_width_m: float, min_pixels: int) -> _Found:
    obj = shard.objects()
    truth = ~is_proposal(obj["label"])
    labeled = np.zeros(shard.n_frames, bool)
    labeled[obj["frame"][truth].astype(np.int64)] = True
    max_depth = shard.store.meta.max_depth_m
    found: _Found = {}
    per = 64
    for block in range(shard.n_blocks):
        lo, hi = block * per, min((block + 1) * per, shard.n_frames)
        if labeled[lo:hi].all():
            continue
        unit = np.float32(shard.store.meta.depth_unit_m)
        depth = shard.read_block(["depth"], block)["depth"].astype(np.float32) * unit
        for j in np.nonzero(~labeled[lo:hi])[0]:
            cand, widths = thin_candidates(
                depth[j], shard.intrinsics.fx, max_width_m=max_width_m, min_pixels=min_pixels, max_depth_m=max_depth
            )
            if widths.size:
                where = np.flatnonzero(cand)
                found[lo + int(j)] = (where, cand.reshape(-1)[where], widths)
    return found


def _write_proposals(
    store: Store, shard: Shard, obj: dict[str, np.ndarray], proposal: np.ndarray, found: _Found
) -> None:
    rows: dict[str, list[object]] = {c: list(np.asarray(v)[~proposal]) for c, v in obj.items()}
    old_frame = obj["frame"][proposal].astype(np.int64)
    old_ids = obj["instance"][proposal]
    per = 64

    def relabel(block: int, inst: np.ndarray) -> np.ndarray:
        inst = inst.copy()
        lo = block * per
        for f, k in zip(old_frame, old_ids, strict=True):  # clear earlier proposals
            if lo <= f < lo + len(inst):
                inst[f - lo][inst[f - lo] == k] = 0
        for j in range(len(inst)):
            if lo + j not in found:
                continue
            where, number, widths = found[lo + j]
            frame = inst[j].reshape(-1)
            base = int(frame.max(initial=0))
            if base + widths.size > np.iinfo(np.uint16).max:
                raise LabelError(f"{store.path}/shards/{shard.id}: frame {lo + j} has no instance ids left")
            free = frame[where] == 0
            frame[where[free]] = number[free] + base
            counts = np.bincount(number[free], minlength=widths.size + 1)
            for n in np.nonzero(counts[1:])[0] + 1:
                rows["frame"].append(lo + j)
                rows["instance"].append(base + int(n))
                rows["pixels"].append(int(counts[n]))
                rows["width_m"].append(float(widths[n - 1]))
                rows["thin"].append(False)
                rows["label"].append(PROPOSED_LABEL)
        return inst

    rewrite_labels(store, shard.id, objects=lambda: rows, instances=relabel)
