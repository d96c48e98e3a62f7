"""Scorers that are not learned: for testing the harness apart from any model.

`geometry_scorer` predicts collisions from the world itself: each primitive, held in the
world frame, is flown as a straight line at its reference velocity from the robot's
position, and the probability is 1 from the first sample where the robot's sphere touches
something. `ignore_obstacles_scorer` says nothing ever collides.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from depthkit.sim.world import World
from depthkit.vehicle.collision import collides
from depthkit.vehicle.primitives import to_reference

__all__ = ["Scorer", "geometry_scorer", "ignore_obstacles_scorer"]

Scorer = Callable[[np.ndarray, np.ndarray], np.ndarray]


def ignore_obstacles_scorer() -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    def score(states: np.ndarray, seqs: np.ndarray) -> np.ndarray:
        return np.zeros((len(states), len(seqs), seqs.shape[1]), np.float32)

    return score


def geometry_scorer(
    world: World,
    pose: Callable[[], tuple[np.ndarray, float]],
    radius: float,
    action_dt: float,
    samples_per_step: int = 3,
    ceiling_m: float | None = None,
) -> Scorer:
    """`pose()` gives the robot's current (position, yaw); the same answer for every sigma point."""

    def score(states: np.ndarray, seqs: np.ndarray) -> np.ndarray:
        position, yaw = pose()
        n, t = seqs.shape[:2]
        refs = np.stack([to_reference(a, yaw) for a in seqs[:, 0]])  # (N, 4), held over the horizon
        times = (np.arange(1, t * samples_per_step + 1) / samples_per_step) * action_dt  # (K,)
        pts = position[None, None] + refs[:, None, :3] * times[None, :, None]  # (N, K, 3)
        hit = collides(world, pts.reshape(-1, 3), radius, ceiling_m).reshape(n, t, samples_per_step).any(-1)
        probs = np.maximum.accumulate(hit, axis=1).astype(np.float32)
        return np.broadcast_to(probs[None], (len(states), n, t)).copy()

    return score
