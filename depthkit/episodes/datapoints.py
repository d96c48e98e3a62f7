"""Collision datapoints d = (x_t, s_t, a_{t:t+T}, c_{t+1:t+T}) from recorded episodes.

Conventions of an episode of R steps: step k starts with frame x_k and state s_k, flies
action a_k for one action step, and ``collided[k]`` says whether the robot hit something
during it (an episode ends at its first collision or at its timeout). For step t:

- if the executed future covers T steps, a = a_{t:t+T} and label j (j = 0..T-1, i.e.
  c_{t+1+j}) is 1 from the collision step on;
- near the end of a collision episode, padding fills the horizon and every label from the
  collision on is 1 (whatever is flown after a crash, it stays a crash);
- the tails of timeout episodes are dropped: their future is unknown.

Padding (``pad``): ``"hold"`` (default) continues the last executed action, so a padded
sequence looks like every other one, a primitive held in the vehicle frame. ``"random"``
fills it with uniformly drawn primitives, one per step, as the paper describes. Because
episodes fly primitives held for T steps, random padding is recognisable, and near the end
of an episode only collision datapoints are padded: a network given state and actions
alone (``train cpn --blind``) learns where the padding starts, i.e. when the crash comes,
without looking at the image, and the planner's held primitives never show that cue.

Counterfactual datapoints (`alternative_datapoints`): episodes collected with
``alternatives`` also record, per step, random primitives flown from that step's state and
the step each would first have collided at; each gives one more datapoint for the same
image, with exact labels and no padding.

A datapoint set is an index (episode shard, frame) plus (m, T, 4) actions, (m, T) labels,
the (m, 6) states and a flip flag, so latents can replace images without copying them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from depthkit.episodes.errors import EpisodeError
from depthkit.vehicle.primitives import from_reference, sample_primitive

__all__ = [
    "PAD_MODES",
    "Datapoints",
    "PadMode",
    "alternative_datapoints",
    "balance",
    "check_pad",
    "concat",
    "episode_datapoints",
    "flip_actions",
    "flip_state",
    "with_flips",
]

PadMode = Literal["hold", "random"]
PAD_MODES: tuple[PadMode, ...] = ("hold", "random")

# indices negated by a left-right mirror
STATE_FLIP = np.array([1, -1, 1, -1, -1, 1], dtype=np.float32)  # v_x, v_y, v_z, ω_z, roll, pitch
ACTION_FLIP = np.array([1, -1, 1, -1], dtype=np.float32)  # v_x^r, v_y^r, v_z^r, δ^r


def flip_state(state: np.ndarray) -> np.ndarray:
    return (np.asarray(state, np.float32) * STATE_FLIP).astype(np.float32)


def flip_actions(actions: np.ndarray) -> np.ndarray:
    return (np.asarray(actions, np.float32) * ACTION_FLIP).astype(np.float32)


@dataclass
class Datapoints:
    episode: np.ndarray  # (m,) int32: which episode shard (position in `shards`)
    frame: np.ndarray  # (m,) int32: step index within that shard
    state: np.ndarray  # (m, 6) float32
    actions: np.ndarray  # (m, T, 4) float32
    labels: np.ndarray  # (m, T) float32
    flipped: np.ndarray  # (m,) bool
    padded: np.ndarray  # (m,) int32: how many padding actions fill the horizon

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def positive_ratio(self) -> float:
        return float((self.labels.max(axis=1) > 0).mean()) if len(self) else 0.0

    def take(self, idx: np.ndarray) -> Datapoints:
        return Datapoints(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))


def concat(parts: list[Datapoints]) -> Datapoints:
    if not parts:
        raise EpisodeError("no datapoints to combine")
    return Datapoints(*(np.concatenate([getattr(p, f) for p in parts]) for f in Datapoints.__dataclass_fields__))


def check_pad(pad: str, where: str = "") -> None:
    """Refuse an unknown padding mode; `where` (a path) prefixes the message."""
    if pad not in PAD_MODES:
        raise EpisodeError(f"{where + ': ' if where else ''}unknown padding {pad!r} (choose {' or '.join(PAD_MODES)})")


def _pad(rng: np.random.Generator, n: int, v_max: float) -> np.ndarray:
    return np.stack([sample_primitive(rng, v_max) for _ in range(n)]) if n else np.zeros((0, 4), np.float32)


def _padding(pad: PadMode, executed: np.ndarray, n: int, rng: np.random.Generator, v_max: float) -> np.ndarray:
    """`n` actions after `executed`: its last one held, or random primitives."""
    if pad == "hold":
        return np.repeat(np.asarray(executed[-1:], np.float32), n, axis=0)
    return _pad(rng, n, v_max)


def episode_datapoints(
    states: np.ndarray,
    actions: np.ndarray,
    collided: np.ndarray,
    *,
    horizon: int,
    v_max: float,
    rng: np.random.Generator,
    episode: int = 0,
    frames: np.ndarray | None = None,
    references: np.ndarray | None = None,
    yaws: np.ndarray | None = None,
    pad: PadMode = "hold",
) -> Datapoints:
    """Datapoints of one episode (arrays of its R steps); `frames` maps steps to stored frames.

    With `references` ([v_ref world, yaw target] per step) and `yaws`, each sequence is
    expressed in the vehicle frame at its first step t, so a primitive held for the whole
    horizon is a constant sequence, as in the planner's library. Without them the stored
    per-step actions are used as they are.
    """
    r = len(actions)
    check_pad(pad)
    if horizon < 1:
        raise EpisodeError(f"horizon must be at least 1, got {horizon}")
    if not (len(states) == len(collided) == r):
        raise EpisodeError(f"episode arrays disagree: {len(states)} states, {r} actions, {len(collided)} flags")
    hits = np.flatnonzero(np.asarray(collided, bool))
    k_c = int(hits[0]) if hits.size else None
    last = r if k_c is None else k_c + 1  # steps after a collision are not part of the episode
    frames = np.arange(r) if frames is None else np.asarray(frames)
    out_a, out_c, keep, pads = [], [], [], []
    for t in range(last):
        future = last - t
        if references is not None and yaws is not None:
            executed = from_reference(references[t : min(t + horizon, last)], float(yaws[t]))
        else:
            executed = actions[t : min(t + horizon, last)]
        if future >= horizon:
            a = executed
            n_pad = 0
        elif k_c is not None:
            n_pad = horizon - future
            a = np.concatenate([executed, _padding(pad, executed, n_pad, rng, v_max)])
        else:
            continue  # timeout tail: unknown future
        steps = t + np.arange(horizon)
        c = (steps >= k_c).astype(np.float32) if k_c is not None else np.zeros(horizon, np.float32)
        out_a.append(np.asarray(a, np.float32))
        out_c.append(c)
        keep.append(t)
        pads.append(n_pad)
    m = len(keep)
    idx = np.asarray(keep, dtype=np.int64)
    return Datapoints(
        episode=np.full(m, episode, np.int32),
        frame=frames[idx].astype(np.int32) if m else np.zeros(0, np.int32),
        state=np.asarray(states, np.float32)[idx].reshape(m, -1) if m else np.zeros((0, 6), np.float32),
        actions=np.stack(out_a) if m else np.zeros((0, horizon, 4), np.float32),
        labels=np.stack(out_c) if m else np.zeros((0, horizon), np.float32),
        flipped=np.zeros(m, bool),
        padded=np.asarray(pads, np.int32),
    )


def alternative_datapoints(
    states: np.ndarray,
    yaws: np.ndarray,
    references: np.ndarray,
    first_hit: np.ndarray,
    *,
    horizon: int,
    episode: int = 0,
    frames: np.ndarray | None = None,
) -> Datapoints:
    """Datapoints of the alternatives recorded at R steps: `references` (R, K, 4), `first_hit` (R, K).

    Each primitive, held in the world frame, is a constant sequence in the vehicle frame of its
    step; its label j is 1 from the first colliding step on. `horizon` must not be longer than
    the one the alternatives were flown for (the future past it is unknown).
    """
    refs = np.asarray(references, np.float64)
    r, k = refs.shape[:2]
    if horizon < 1:
        raise EpisodeError(f"horizon must be at least 1, got {horizon}")
    if np.asarray(first_hit).shape != (r, k) or len(states) != r or len(yaws) != r:
        raise EpisodeError(f"alternative arrays disagree: {refs.shape} references, {np.shape(first_hit)} first hits")
    frames = np.arange(r) if frames is None else np.asarray(frames)
    acts = from_reference(refs, np.asarray(yaws, np.float64)[:, None])  # (R, K, 4)
    labels = (np.arange(horizon)[None, None] >= np.asarray(first_hit)[..., None]).astype(np.float32)
    m = r * k
    return Datapoints(
        episode=np.full(m, episode, np.int32),
        frame=np.repeat(frames, k).astype(np.int32),
        state=np.repeat(np.asarray(states, np.float32), k, axis=0).reshape(m, -1),
        actions=np.repeat(acts.reshape(m, 1, 4), horizon, axis=1).astype(np.float32),
        labels=labels.reshape(m, horizon),
        flipped=np.zeros(m, bool),
        padded=np.zeros(m, np.int32),
    )


def with_flips(dp: Datapoints) -> Datapoints:
    """Add the mirrored copy of every datapoint (image flipped left-right when read)."""
    mirrored = Datapoints(
        dp.episode.copy(),
        dp.frame.copy(),
        flip_state(dp.state),
        flip_actions(dp.actions),
        dp.labels.copy(),
        ~dp.flipped,
        dp.padded.copy(),
    )
    return concat([dp, mirrored])


def balance(
    dp: Datapoints, target_ratio: float, rng: np.random.Generator, v_max: float, pad: PadMode = "hold"
) -> Datapoints:
    """Replicate positives up to `target_ratio` positives; with random padding each copy gets fresh padding."""
    check_pad(pad)
    if not 0 < target_ratio < 1:
        raise EpisodeError(f"--balance ratio must be between 0 and 1, got {target_ratio}")
    pos = np.flatnonzero(dp.labels.max(axis=1) > 0)
    n_pos, n = len(pos), len(dp)
    if n_pos == 0 or n_pos / n >= target_ratio:
        return dp
    need = int(np.ceil((target_ratio * n - n_pos) / (1 - target_ratio)))
    picks = rng.choice(pos, size=need, replace=True)
    copies = dp.take(picks)
    if pad == "random":  # held padding is part of the sequence: plain copies
        for j in range(len(copies)):
            p = int(copies.padded[j])
            if p:
                fresh = _pad(rng, p, v_max)
                copies.actions[j, -p:] = flip_actions(fresh) if copies.flipped[j] else fresh
    return concat([dp, copies])
