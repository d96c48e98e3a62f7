"""The seVAE's per-pixel loss weights for thin obstacles.

For one image and each instance k that is thin with pixel count p_k > p_min, every pixel of
k weighs ν = max(W_const / p_k, ν_min); every other pixel (background, non-thin instances,
thin instances of at most p_min pixels) weighs 1. Defaults are the paper's values:
W_const = 6000, ν_min = 15, p_min = 40, with pixel counts at store resolution.

depthkit follows the paper by default: counts are taken per image and per instance. The
authors' public training code instead pools pixel counts over the whole batch and keys them on
semantic label ids, so its weights depend on batch composition; `pool_batch_weights` does
that (every thin pixel of a batch in one count, so about ν_min everywhere), for
``train sevae --weights batch``.

`thin_weights` is the one implementation, used by loaders, exports and previews alike. It is
vectorised within each image with no Python loop over instances: pixels are grouped into
runs of equal ids in raster order, and one ``bincount`` over the thin runs counts every thin
instance at once. Images of a batch are done one after another, so that each one's working
set stays in cache; that is faster than one pass over a whole batch.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar, cast

import numpy as np

from depthkit.label.errors import LabelError

if TYPE_CHECKING:
    import torch

    from depthkit.store.shard import Shard

__all__ = [
    "PROPOSED_LABEL",
    "FrameWeigher",
    "WeightConfig",
    "is_proposal",
    "pool_batch_weights",
    "shard_weights",
    "thin_id_lists",
    "thin_instance_ids",
    "thin_rows",
    "thin_weights",
]

PROPOSED_LABEL = "proposed"  # objects/label of machine proposals; never ground truth


def is_proposal(labels: np.ndarray) -> np.ndarray:
    """Which rows of an objects ``label`` column (any string dtype) are machine proposals."""
    return np.asarray([str(v) == PROPOSED_LABEL for v in labels.tolist()], dtype=bool).reshape(len(labels))


ThinSpec = np.ndarray | Sequence[Iterable[int]] | Iterable[int]
Weights = TypeVar("Weights", np.ndarray, "torch.Tensor")


@dataclass(frozen=True)
class WeightConfig:
    """Parameters of the weighting (the paper's values by default)."""

    w_const: float = 6000.0
    nu_min: float = 15.0
    p_min: int = 40

    def __post_init__(self) -> None:
        # `not x > 0`, not `x <= 0`: NaN fails it too
        if not (0 < self.w_const < np.inf and 0 < self.nu_min < np.inf) or self.p_min < 0:
            raise LabelError(
                f"weight parameters must be positive (w_const={self.w_const}, nu_min={self.nu_min}, p_min={self.p_min})"
            )


def thin_id_lists(thin: ThinSpec, n_frames: int, n_ids: int, *, batched: bool) -> list[np.ndarray]:
    """Per frame, the sorted thin instance ids (int64) that can occur, i.e. 0 < id < `n_ids`.

    `thin` is a boolean lookup indexed by id (1-D, shared by all frames, or 2-D, one row per
    frame), a sequence of thin-id collections (one per frame), or, for a single image, one
    collection of ids. Id 0 (no instance) is never thin.
    """
    if isinstance(thin, np.ndarray) and thin.dtype == np.bool_:
        if thin.ndim == 1:
            shared = np.nonzero(thin[:n_ids])[0]
            rows = [shared] * n_frames
        elif thin.ndim == 2:
            if thin.shape[0] != n_frames:
                raise LabelError(f"thin lookup has {thin.shape[0]} rows for {n_frames} frames")
            rows = [np.nonzero(row[:n_ids])[0] for row in thin]
        else:
            raise LabelError(f"thin lookup must be 1-D or 2-D, got shape {thin.shape}")
    else:
        single = np.asarray(thin).ravel() if isinstance(thin, np.ndarray) else thin
        per_frame = list(cast(Iterable[Any], thin)) if batched else [single]
        if len(per_frame) != n_frames:
            raise LabelError(f"{len(per_frame)} thin-id lists for {n_frames} frames")
        rows = [np.unique(np.asarray(f if isinstance(f, np.ndarray) else list(f), dtype=np.int64)) for f in per_frame]
        for r in rows:
            if r.size and r[0] < 0:
                raise LabelError(f"thin instance ids must be non-negative, got {int(r[0])}")
    return [r[(r > 0) & (r < n_ids)].astype(np.int64) for r in rows]


def thin_weights(
    instances: np.ndarray,
    thin: ThinSpec,
    *,
    w_const: float = 6000.0,
    nu_min: float = 15.0,
    p_min: int = 40,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Per-pixel loss weights ν (float32, shape of `instances`) for (H, W) or (B, H, W) ids.

    `thin` says which instance ids are thin obstacles: see `thin_id_lists`. Counts are per
    image and per instance, as in the paper (not batch-pooled as in the authors' code).
    `out`, a C-contiguous float32 array of the same shape, is filled and returned instead of
    a new array (loaders reuse one per batch).
    """
    inst = np.asarray(instances)
    if inst.ndim not in (2, 3):
        raise LabelError(f"instances must be (H, W) or (B, H, W), got shape {inst.shape}")
    if inst.dtype.kind not in "ui":
        raise LabelError(f"instances must hold integer ids, got {inst.dtype}")
    batched = inst.ndim == 3
    batch = np.ascontiguousarray(inst if batched else inst[None])
    n_frames = batch.shape[0]
    if out is None:
        out = np.empty(inst.shape, dtype=np.float32)
    elif out.shape != inst.shape or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise LabelError(f"out must be a C-contiguous float32 array of shape {inst.shape}")
    out = out if batched else out[None]
    if batch.size == 0:
        return out if batched else out[0]
    n_ids = int(batch.max()) + 1
    if (batch.dtype.kind == "i" and int(batch.min()) < 0) or n_ids > _MAX_IDS:
        raise LabelError(f"instance ids must lie in 0..{_MAX_IDS - 1}")
    lists = thin_id_lists(thin, n_frames, n_ids, batched=batched)
    slots = np.zeros(n_ids, dtype=np.int32)
    for b in range(n_frames):
        _frame_weights(batch[b].reshape(-1), lists[b], slots, out[b].reshape(-1), w_const, nu_min, p_min)
    return out if batched else out[0]


_MAX_IDS = 1 << 16  # instance maps are uint16


class FrameWeigher:
    """`thin_weights` of one image into a given array, for loaders that call it per frame.

    It skips the argument checks and keeps one id table for all calls; `thin_ids` must be
    sorted, unique, positive and below 65536 (as `thin_id_lists` gives them).
    """

    def __init__(self, config: WeightConfig | None = None) -> None:
        self.config = config or WeightConfig()
        self._slots = np.zeros(_MAX_IDS, dtype=np.int32)

    def __call__(self, instances: np.ndarray, thin_ids: np.ndarray, out: np.ndarray) -> None:
        """Fill the C-contiguous float32 `out` with ν of the (H, W) `instances`."""
        if not out.flags.c_contiguous or out.dtype != np.float32:
            raise LabelError("out must be a C-contiguous float32 array")
        cfg = self.config
        flat = np.ascontiguousarray(instances).reshape(-1)
        _frame_weights(flat, thin_ids, self._slots, out.reshape(-1), cfg.w_const, cfg.nu_min, cfg.p_min)


def _frame_weights(
    flat: np.ndarray,
    thin_ids: np.ndarray,
    slots: np.ndarray,
    out: np.ndarray,
    w_const: float,
    nu_min: float,
    p_min: int,
) -> None:
    """ν of one image into `out`, working on runs of equal ids in raster order.

    Instance maps are piecewise constant, so an image has a few thousand runs for its
    hundred thousand pixels. Per pixel there are two vectorised passes (finding where the id
    changes, and writing ones); counting and the thin weights' fill touch only runs and
    thin pixels. `slots` is a zeroed id -> slot table, left zeroed.
    """
    out.fill(1.0)
    if not thin_ids.size:
        return
    starts = np.concatenate((np.zeros(1, np.intp), (flat[1:] != flat[:-1]).nonzero()[0] + 1))
    lengths = np.diff(starts, append=flat.size)
    slots[thin_ids] = np.arange(1, thin_ids.size + 1, dtype=np.int32)
    run_slot = slots[flat[starts]]
    slots[thin_ids] = 0
    thin_runs = run_slot.nonzero()[0]
    if not thin_runs.size:
        return
    run_slot = run_slot[thin_runs]
    counts = np.bincount(run_slot, weights=lengths[thin_runs], minlength=thin_ids.size + 1)
    heavy = counts > p_min
    nu = np.ones(counts.shape, dtype=np.float32)
    nu[heavy] = np.maximum(np.float32(w_const) / counts[heavy].astype(np.float32), np.float32(nu_min))
    run_nu = nu[run_slot]
    fill = run_nu != 1
    if not fill.any():
        return
    s, n = starts[thin_runs][fill], lengths[thin_runs][fill]
    first = np.cumsum(n) - n  # where each run's pixels begin among the filled pixels
    index = np.repeat(s - first, n) + np.arange(int(n.sum()), dtype=np.intp)
    out[index] = np.repeat(run_nu[fill], n)


def pool_batch_weights(weight: Weights, config: WeightConfig | None = None, area_scale: float = 1.0) -> Weights:
    """The batch-pooled weights of the authors' code from per-image ones (any shape, numpy or torch).

    Every thin pixel of the batch (ν ≠ 1: an instance above p_min in its image) weighs
    max(W_const / P, ν_min), where P counts the batch's thin pixels times `area_scale` (the
    store's pixels per pixel of `weight`, when it was resized to the model's size); the rest
    weigh 1."""
    cfg = config or WeightConfig()
    thin = weight != 1.0
    count = float(thin.sum()) * area_scale
    nu = max(cfg.w_const / count, cfg.nu_min) if count > 0 else 1.0
    return weight * 0.0 + 1.0 + thin * (nu - 1.0)


def shard_weights(
    shard: Shard,
    start: int = 0,
    stop: int | None = None,
    *,
    include_proposals: bool = False,
    config: WeightConfig | None = None,
) -> np.ndarray:
    """ν for frames [start, stop) of a shard, thin ids taken from its objects table.

    Ground-truth thin instances (``thin`` true) always count; machine proposals (label
    ``proposed``) count only with `include_proposals`.
    """
    cfg = config or WeightConfig()
    stop = shard.n_frames if stop is None else stop
    inst = shard.read(["instances"], start, stop)["instances"]
    thin_ids = thin_instance_ids(shard.objects(), start, stop, include_proposals=include_proposals)
    return thin_weights(inst, thin_ids, w_const=cfg.w_const, nu_min=cfg.nu_min, p_min=cfg.p_min)


def thin_rows(objects: Mapping[str, np.ndarray], *, include_proposals: bool) -> np.ndarray:
    """Per row of an objects table, whether it counts as thin (see `thin_instance_ids`).

    A proposal counts only on a frame without ground truth: where a person (or the
    simulator) labelled the frame, their labels stand alone."""
    is_thin = np.asarray(objects["thin"], dtype=bool)
    if include_proposals:
        proposal = is_proposal(np.asarray(objects["label"]))
        frame = np.asarray(objects["frame"], dtype=np.int64)
        labelled = np.isin(frame, frame[~proposal])
        is_thin = is_thin | (proposal & ~labelled)
    return is_thin


def thin_instance_ids(
    objects: Mapping[str, np.ndarray], start: int, stop: int, *, include_proposals: bool
) -> list[np.ndarray]:
    """Per frame of [start, stop), the sorted thin instance ids (int64, > 0) of an objects table.

    The one rule for which instances are thin, shared by weights, loaders and exports:
    ground-truth thin rows (``thin`` true) always count; machine proposals (label
    ``proposed``) count only with `include_proposals`, and only on frames without ground truth.
    """
    n = max(stop - start, 0)
    frame = np.asarray(objects["frame"], dtype=np.int64)
    is_thin = thin_rows(objects, include_proposals=include_proposals)
    ids = np.asarray(objects["instance"], dtype=np.int64)
    sel = (frame >= start) & (frame < stop) & is_thin & (ids > 0)
    frame, ids = frame[sel] - start, ids[sel]
    order = np.lexsort((ids, frame))
    frame, ids = frame[order], ids[order]
    bounds = np.searchsorted(frame, np.arange(n + 1))
    return [np.unique(ids[bounds[i] : bounds[i + 1]]) for i in range(n)]
