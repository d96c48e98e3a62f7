"""The unlabelled frames most worth a person's time, spread over the recordings.

A person correcting proposals labels a frame in a fraction of the time it takes to draw one,
and a frame teaches the seVAE most where it holds thin structures it does not know yet.
`suggest_frames` ranks the frames without ground-truth objects by what their stored
proposals (``label auto --propose``) show: how many thin structures, how much of the image
they cover, and how many of them are uncertain (small, or near the width limit). It then
takes frames shard by shard in turn (best shard first), never two within `min_gap` frames of
each other in one shard, so that N suggestions cover N different moments of as many
recordings as there are, not one burst of neighbouring frames. Ties are broken by `seed`.

Given the current seVAE's reconstruction error on each frame's proposal pixels
(`depthkit.eval.proposal_error`, ``label suggest --model``), a frame also gains that error
over its median across the frames: one a typical error, more where the model smears the
proposed structures into the background and a label would teach it most.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from depthkit.label.candidates import DEFAULT_MAX_WIDTH_M
from depthkit.label.errors import LabelError
from depthkit.label.weights import is_proposal
from depthkit.store.store import Store

__all__ = ["FrameInterest", "SuggestConfig", "frame_interest", "suggest_frames"]


@dataclass(frozen=True)
class SuggestConfig:
    count: int
    seed: int = 0
    min_gap: int = 10  # frames between two suggestions of one shard
    max_width_m: float = DEFAULT_MAX_WIDTH_M
    uncertain_pixels: int = 120  # proposals smaller than this are unsure of themselves

    def __post_init__(self) -> None:
        if self.count < 1:
            raise LabelError(f"--count must be at least 1, got {self.count}")
        if self.min_gap < 0:
            raise LabelError(f"--min-gap must be 0 or more, got {self.min_gap}")


@dataclass(frozen=True)
class FrameInterest:
    """Why one frame is worth labelling."""

    shard: str
    frame: int
    proposals: int
    uncertain: int
    pixels: int
    score: float
    error: float = math.nan  # the seVAE's MSE on the proposal pixels over its median (if given)


Errors = Mapping[tuple[str, int], float]  # (shard, frame) -> reconstruction error on proposals


def frame_interest(store: Store, sid: str, cfg: SuggestConfig, errors: Errors | None = None) -> list[FrameInterest]:
    """Every frame of shard `sid` without ground-truth objects, with its interest
    (`errors`: reconstruction errors already divided by their median)."""
    shard = store.shard(sid)
    obj = shard.objects()
    proposal = is_proposal(obj["label"])
    frame = obj["frame"].astype(np.int64)
    labelled = np.zeros(shard.n_frames, bool)
    labelled[frame[~proposal]] = True
    n = shard.n_frames
    count = np.bincount(frame[proposal], minlength=n)
    pixels = np.bincount(frame[proposal], weights=obj["pixels"][proposal].astype(np.float64), minlength=n)
    width = np.asarray(obj["width_m"], np.float64)[proposal]
    unsure = (obj["pixels"][proposal] < cfg.uncertain_pixels) | (width > 0.8 * cfg.max_width_m)
    uncertain = np.bincount(frame[proposal], weights=unsure.astype(np.float64), minlength=n)
    area = store.meta.height * store.meta.width
    # structures count most, unsure ones twice (a person settles them), coverage breaks ties
    score = count + uncertain + pixels / area
    errors = errors or {}
    out = []
    for f in range(n):
        if labelled[f]:
            continue
        error = errors.get((sid, f), math.nan)
        gain = 0.0 if math.isnan(error) else error
        out.append(
            FrameInterest(sid, f, int(count[f]), int(uncertain[f]), int(pixels[f]), float(score[f]) + gain, error)
        )
    return out


def suggest_frames(
    store: Store, cfg: SuggestConfig, shard_ids: list[str] | None = None, errors: Errors | None = None
) -> list[FrameInterest]:
    """`cfg.count` frames to label (fewer if fewer qualify), spread over shards; in the order picked.
    `errors`: the seVAE's reconstruction error on each frame's proposal pixels (optional)."""
    ids = shard_ids or store.shard_ids()
    typical = float(np.median(list(errors.values()))) if errors else 0.0
    scaled = {k: v / typical for k, v in errors.items()} if errors and typical > 0 else None
    per_shard = {sid: frame_interest(store, sid, cfg, scaled) for sid in ids}
    if not any(f.proposals for frames in per_shard.values() for f in frames):
        raise LabelError(
            f"{store.path}: no proposals on unlabelled frames to rank; run 'depthkit label auto {store.path} --propose'"
        )
    rng = np.random.default_rng(cfg.seed)
    queues: dict[str, list[FrameInterest]] = {}
    for sid, frames in per_shard.items():
        tie = rng.random(len(frames))
        order = sorted(range(len(frames)), key=lambda i: (-frames[i].score, tie[i]))
        queues[sid] = [frames[i] for i in order]
    chosen: list[FrameInterest] = []
    taken: dict[str, list[int]] = {sid: [] for sid in ids}
    # shards in the order of their best frame (ties: seeded), one frame from each per round
    shard_tie = dict(zip(ids, rng.random(len(ids)), strict=True))
    rounds = sorted((sid for sid in ids if queues[sid]), key=lambda s: (-queues[s][0].score, shard_tie[s]))
    while len(chosen) < cfg.count and rounds:
        still: list[str] = []
        for sid in rounds:
            queue = queues[sid]
            while queue and any(abs(queue[0].frame - t) < max(cfg.min_gap, 1) for t in taken[sid]):
                queue.pop(0)
            if not queue:
                continue
            pick = queue.pop(0)
            chosen.append(pick)
            taken[sid].append(pick.frame)
            still.append(sid)
            if len(chosen) == cfg.count:
                break
        rounds = still
    return chosen
