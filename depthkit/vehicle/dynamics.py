"""A multirotor with a velocity-and-yaw tracking controller.

Frames: world z up; the vehicle frame is yaw-aligned (x forward, y left, z up). The
velocity follows its reference with a first-order lag and an acceleration limit; roll and
pitch are the tilts that produce the commanded horizontal acceleration (forward
acceleration pitches the nose down: pitch > 0; acceleration to the left rolls right-side
up: roll < 0); yaw turns toward its target with a rate limit.

An action a = [v_x^r, v_y^r, v_z^r, δ^r] gives the velocity reference in the vehicle frame
at the moment the action starts and the steering angle δ from the yaw at that moment; the
partial state is s = [v_x, v_y, v_z (vehicle frame), ω_z, roll, pitch].
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from depthkit.vehicle.errors import VehicleError

__all__ = ["Robot", "RobotConfig", "RobotState", "Timing", "collision_substeps", "yaw_matrix"]


G = 9.81


def collision_substeps(substeps: int, substeps_per_frame: int) -> list[int]:
    """Indices, within a path of `substeps` substeps, that are checked for collisions.

    The first substep of every camera frame, then the last substep (listed twice when it
    is also a frame's first, so every action step has the same number of checks).
    """
    return [*range(0, substeps, substeps_per_frame), substeps - 1]


@dataclass(frozen=True)
class Timing:
    """Camera rate, action step and horizon, as the authors' seVAE configuration."""

    camera_hz: float = 15.0
    frames_per_action: int = 5
    horizon: int = 15
    v_max: float = 2.0
    substeps_per_frame: int = 10  # integration at 150 Hz

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise VehicleError(f"horizon must be at least 1, got {self.horizon}")
        if not 0 < self.v_max < np.inf:  # NaN fails too
            raise VehicleError(f"--v-max must be positive and finite, got {self.v_max}")
        if self.camera_hz <= 0 or self.frames_per_action < 1 or self.substeps_per_frame < 1:
            raise VehicleError("camera rate, frames per action and substeps must be positive")

    @property
    def dt(self) -> float:
        return 1.0 / (self.camera_hz * self.substeps_per_frame)

    @property
    def action_dt(self) -> float:
        return self.frames_per_action / self.camera_hz

    @property
    def substeps_per_action(self) -> int:
        return self.frames_per_action * self.substeps_per_frame


@dataclass(frozen=True)
class RobotConfig:
    radius: float = 0.3
    velocity_lag_s: float = 0.35
    max_accel: float = 4.0
    yaw_lag_s: float = 0.25
    max_yaw_rate: float = 1.2  # rad/s
    max_tilt: float = 0.6  # rad

    def __post_init__(self) -> None:
        if not all(0 < v < np.inf for v in (self.radius, self.velocity_lag_s, self.max_accel)):
            raise VehicleError("robot radius, velocity lag and acceleration limit must be positive")
        if self.yaw_lag_s <= 0 or self.max_yaw_rate <= 0:
            raise VehicleError("yaw lag and yaw-rate limit must be positive")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class RobotState:
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # world frame
    yaw: float = 0.0
    yaw_rate: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0

    def copy(self) -> RobotState:
        return RobotState(self.position.copy(), self.velocity.copy(), self.yaw, self.yaw_rate, self.roll, self.pitch)

    def partial(self) -> np.ndarray:
        """s = [v_x, v_y, v_z in the yaw-aligned frame, ω_z, roll, pitch] (float32)."""
        v = yaw_matrix(self.yaw).T @ self.velocity
        return np.array([v[0], v[1], v[2], self.yaw_rate, self.roll, self.pitch], dtype=np.float32)

    def camera_pose(self) -> np.ndarray:
        """4x4 world pose of the body (x forward, y left, z up), roll/pitch/yaw applied."""
        cr, sr = np.cos(self.roll), np.sin(self.roll)
        cp, sp = np.cos(self.pitch), np.sin(self.pitch)
        rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        pose = np.eye(4)
        pose[:3, :3] = yaw_matrix(self.yaw) @ ry @ rx
        pose[:3, 3] = self.position
        return pose


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


class Robot:
    """Integrates the robot; `act` runs one action step (substeps at `timing.dt`)."""

    def __init__(self, config: RobotConfig | None = None, timing: Timing | None = None) -> None:
        self.config = config or RobotConfig()
        self.timing = timing or Timing()

    def substep(self, state: RobotState, v_ref_world: np.ndarray, yaw_target: float) -> RobotState:
        cfg, dt = self.config, self.timing.dt
        accel = (v_ref_world - state.velocity) / cfg.velocity_lag_s
        norm = float(np.linalg.norm(accel))
        if norm > cfg.max_accel:
            accel = accel * (cfg.max_accel / norm)
        s = state.copy()
        s.velocity = state.velocity + accel * dt
        s.position = state.position + s.velocity * dt
        rate = _wrap(yaw_target - state.yaw) / cfg.yaw_lag_s
        s.yaw_rate = float(np.clip(rate, -cfg.max_yaw_rate, cfg.max_yaw_rate))
        s.yaw = _wrap(state.yaw + s.yaw_rate * dt)
        body = yaw_matrix(s.yaw).T @ accel
        s.pitch = float(np.clip(np.arctan2(body[0], G), -cfg.max_tilt, cfg.max_tilt))
        s.roll = float(np.clip(-np.arctan2(body[1], G), -cfg.max_tilt, cfg.max_tilt))
        return s

    def act(self, state: RobotState, action: np.ndarray, substeps: int | None = None) -> list[RobotState]:
        """Fly `action` for one action step; returns the state after every substep."""
        v_ref = yaw_matrix(state.yaw) @ np.asarray(action[:3], dtype=np.float64)
        yaw_target = state.yaw + float(action[3])
        out = []
        s = state
        for _ in range(substeps or self.timing.substeps_per_action):
            s = self.substep(s, v_ref, yaw_target)
            out.append(s)
        return out

    def rollout_positions(self, state: RobotState, references: np.ndarray, steps: int) -> np.ndarray:
        """Positions (K, steps, C, 3) of K primitives, each held in the world frame from `state`.

        `references` (K, 4) are [v_ref world, yaw target], as `fly_episode` holds them; the
        integration is `substep`'s, vectorised over K, and the C positions per action step are
        those `step_collision` checks (`collision_substeps`: every camera frame, and the step's end).
        """
        cfg, t = self.config, self.timing
        refs = np.asarray(references, np.float64).reshape(-1, 4)
        k = len(refs)
        pos = np.repeat(state.position[None].astype(np.float64), k, axis=0)
        vel = np.repeat(state.velocity[None].astype(np.float64), k, axis=0)
        yaw = np.full(k, state.yaw, np.float64)
        checks = collision_substeps(t.substeps_per_action, t.substeps_per_frame)
        out = np.empty((k, steps, len(checks), 3))
        for step in range(steps):
            # the action re-expressed at the step's start: the same v_ref, the yaw target within ±π
            target = yaw + (refs[:, 3] - yaw + np.pi) % (2 * np.pi) - np.pi
            c = 0
            for sub in range(t.substeps_per_action):
                accel = (refs[:, :3] - vel) / cfg.velocity_lag_s
                norm = np.linalg.norm(accel, axis=1, keepdims=True)
                accel = np.where(norm > cfg.max_accel, accel * (cfg.max_accel / np.maximum(norm, 1e-12)), accel)
                vel = vel + accel * t.dt
                pos = pos + vel * t.dt
                rate = np.clip(
                    ((target - yaw + np.pi) % (2 * np.pi) - np.pi) / cfg.yaw_lag_s, -cfg.max_yaw_rate, cfg.max_yaw_rate
                )
                yaw = (yaw + rate * t.dt + np.pi) % (2 * np.pi) - np.pi
                if sub == checks[c]:
                    while c < len(checks) and checks[c] == sub:
                        out[:, step, c] = pos
                        c += 1
        return out
