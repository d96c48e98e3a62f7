"""The unlabelled frames most worth a person's time, spread over the recordings.

A person correcting proposals labels a frame in a fraction of the time it takes to draw one,
and a frame teaches the seVAE most where it holds thin structures it does not know yet.
`suggest_frames` ranks the frames without ground-truth objects by what their stored
proposals (``label auto --propose``) show: how many thin structures, how much of the image
they cover, and how many of them are uncertain (small, or near the width limit). It then
takes frames shard by shard in turn (best shard first), never two within `min_gap` frames of
each other in one shard, so that N suggestions cover N different moments of as many
recordings as there are, not one burst of neighbouring frames. Ties are broken by `seed`.
"""

from __future__ import annotations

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


def frame_interest(store: Store, sid: str, cfg: SuggestConfig) -> list[FrameInterest]:
    """Every frame of shard `sid` without ground-truth objects, with its interest."""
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
    return [
        FrameInterest(sid, f, int(count[f]), int(uncertain[f]), int(pixels[f]), float(score[f]))
        for f in range(n)
        if not labelled[f]
    ]


def suggest_frames(store: Store, cfg: SuggestConfig, shard_ids: list[str] | None = None) -> list[FrameInterest]:
    """`cfg.count` frames to label (fewer if fewer qualify), spread over shards; in the order picked."""
    ids = shard_ids or store.shard_ids()
    per_shard = {sid: frame_interest(store, sid, cfg) for sid in ids}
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
