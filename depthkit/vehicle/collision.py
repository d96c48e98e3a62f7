"""Whether the vehicle hits the world: one rule for collection, counterfactuals and flight.

The vehicle is a sphere; the ground and an optional ceiling count as obstacles. An action
step is checked at the first substep of every camera frame and at its last substep
(`collision_substeps`), the same points when episodes are collected, when counterfactual
primitives are rolled out (`Robot.rollout_positions`) and when the planner flies a course,
so a crash at the end of a step is not found one step later by one and not at all by another.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from depthkit.vehicle.dynamics import collision_substeps

if TYPE_CHECKING:  # the world's module pulls in the renderer: only its type is needed here
    from depthkit.sim.world import World
    from depthkit.vehicle.dynamics import Robot, RobotState

__all__ = ["collides", "fly_step", "step_collision"]


def collides(world: World, positions: np.ndarray, radius: float, ceiling_m: float | None = None) -> np.ndarray:
    """Whether a sphere of `radius` at each position touches the world (ground and ceiling count)."""
    pts = np.atleast_2d(positions)
    hit = world.signed_distance(pts, limit=radius + 0.1) <= radius
    hit |= pts[:, 2] <= radius
    if ceiling_m is not None:
        hit |= pts[:, 2] >= ceiling_m - radius
    return hit


def step_collision(
    world: World, positions: np.ndarray, substeps_per_frame: int, radius: float, ceiling_m: float | None = None
) -> np.ndarray | None:
    """Where one action step's path (its substep positions, (n, 3)) first hits the world, or None."""
    pts = positions[collision_substeps(len(positions), substeps_per_frame)]
    hit = collides(world, pts, radius, ceiling_m)
    return pts[int(np.argmax(hit))].copy() if hit.any() else None


def fly_step(
    world: World, robot: Robot, state: RobotState, action: np.ndarray, ceiling_m: float | None = None
) -> tuple[list[RobotState], np.ndarray | None]:
    """Fly `action` for one action step from `state`: the substep states and the first hit (or None)."""
    path = robot.act(state, action)
    positions = np.stack([s.position for s in path])
    hit = step_collision(world, positions, robot.timing.substeps_per_frame, robot.config.radius, ceiling_m)
    return path, hit
