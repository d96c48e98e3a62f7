"""Camera poses for simulated frames: drone-like heights, headings and attitude.

``path`` poses follow a smooth collision-free flight along the course (+x): a local
planner steps 0.5 m at a time, choosing among nearby headings and climb rates the one
closest to the course direction that keeps `clearance` from every obstacle, also a short
way ahead; frames are taken at equal distances along the flight. ``random`` poses are
drawn anywhere in free space. Both add small roll and pitch perturbations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from depthkit.sim.world import World

__all__ = ["CameraPose", "PoseMode", "camera_matrix", "sample_poses"]

PoseMode = Literal["path", "random"]
# optical axes in the body frame (x forward, y left, z up): x_cam = -y, y_cam = -z, z_cam = x
_CAM_IN_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class CameraPose:
    matrix: np.ndarray  # 4x4 camera to world, optical axes
    time_s: float


def camera_matrix(position: np.ndarray, yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Camera-to-world (optical axes) for a forward-looking camera on a body at `position`."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    m = np.eye(4)
    m[:3, :3] = rz @ ry @ rx @ _CAM_IN_BODY
    m[:3, 3] = position
    return m


def _attitude(rng: np.random.Generator, sigma_deg: float) -> tuple[float, float]:
    lim = math.radians(3 * sigma_deg)
    pitch, roll = np.clip(rng.normal(0.0, math.radians(sigma_deg), size=2), -lim, lim)
    return float(pitch), float(roll)


def _random_poses(
    world: World, n: int, rng: np.random.Generator, clearance: float, height: tuple[float, float], sigma: float
) -> list[CameraPose]:
    lo, hi = np.asarray(world.bounds[0]), np.asarray(world.bounds[1])
    out: list[CameraPose] = []
    for _ in range(200):
        cand = rng.uniform([lo[0] + 1, lo[1] + 1, height[0]], [hi[0] - 1, hi[1] - 1, height[1]], size=(4 * n, 3))
        free = cand[world.signed_distance(cand) >= clearance]
        for p in free[: n - len(out)]:
            pitch, roll = _attitude(rng, sigma)
            yaw = float(rng.normal(0.0, math.radians(45.0)))
            out.append(CameraPose(camera_matrix(p, yaw, pitch, roll), len(out) / 15.0))
        if len(out) == n:
            return out
    raise ValueError(f"{world.name}: found only {len(out)} of {n} free camera poses with {clearance} m clearance")


def _path_poses(
    world: World,
    n: int,
    rng: np.random.Generator,
    clearance: float,
    height: tuple[float, float],
    sigma: float,
    speed: float = 1.0,
    step: float = 0.5,
) -> list[CameraPose]:
    lo, hi = np.asarray(world.bounds[0]), np.asarray(world.bounds[1])
    ymin, ymax = lo[1] + 2.0, hi[1] - 2.0
    start = None
    for _ in range(200):
        p = np.array([lo[0] + 1.0, rng.uniform(ymin, ymax), rng.uniform(*height)])
        if world.signed_distance(p[None])[0] >= clearance:
            start = p
            break
    if start is None:
        raise ValueError(f"{world.name}: no free start for a flight with {clearance} m clearance")
    course = (hi[0] - 2.0) - start[0]
    spacing = max(step, course / n)
    turns = np.radians(np.linspace(-40.0, 40.0, 17))
    climbs = np.array([-0.15, 0.0, 0.15])
    yaw, p, travelled, next_frame = 0.0, start, 0.0, 0.0
    out: list[CameraPose] = []
    for _ in range(20 * int(course / step) + 100 * n):
        if travelled >= next_frame:
            pitch, roll = _attitude(rng, sigma)
            out.append(
                CameraPose(
                    camera_matrix(p, yaw + float(rng.normal(0, math.radians(3))), pitch, roll), travelled / speed
                )
            )
            next_frame += spacing
            if len(out) == n:
                return out
        yaws = yaw + np.repeat(turns, len(climbs))
        dz = np.tile(climbs, len(turns))
        d = np.stack([np.cos(yaws), np.sin(yaws), dz], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        nxt = p + step * d
        ahead = p + 4 * step * d
        ok = (world.signed_distance(nxt) >= clearance) & (world.signed_distance(ahead) >= 0.5 * clearance)
        ok &= (nxt[:, 1] > ymin) & (nxt[:, 1] < ymax) & (nxt[:, 2] > height[0]) & (nxt[:, 2] < height[1])
        if not ok.any():
            yaw += math.pi / 2  # hover and turn
            continue
        cost = np.abs(np.angle(np.exp(1j * yaws))) + 0.5 * np.abs(yaws - yaw) + 0.2 * np.abs(dz)
        cost += rng.uniform(0, 0.05, size=len(cost))
        k = int(np.argmin(np.where(ok, cost, np.inf)))
        yaw, p = float(np.angle(np.exp(1j * yaws[k]))), nxt[k]
        travelled += step
        if p[0] >= hi[0] - 2.0:
            break
    out += _random_poses(world, n - len(out), rng, clearance, height, sigma) if len(out) < n else []
    return out


def sample_poses(
    world: World,
    n: int,
    rng: np.random.Generator,
    *,
    mode: PoseMode = "path",
    clearance_m: float = 0.6,
    height_m: tuple[float, float] = (0.8, 3.5),
    attitude_sigma_deg: float = 4.0,
) -> list[CameraPose]:
    """`n` camera poses with at least `clearance_m` to every obstacle."""
    if n <= 0:
        raise ValueError(f"need a positive number of poses, got {n}")
    if mode == "path":
        return _path_poses(world, n, rng, clearance_m, height_m, attitude_sigma_deg)
    if mode == "random":
        return _random_poses(world, n, rng, clearance_m, height_m, attitude_sigma_deg)
    raise ValueError(f"unknown pose mode {mode!r} (choose path or random)")
