"""Motion primitives: constant action sequences over the horizon.

The planning library has N_MP = 256 = 8 elevation angles (±20°, less the current pitch) x
32 yaw angles (±0.45 · 87° of the camera's field of view, `HFOV_DEG`), flown at the
commanded forward speed. As in the authors' library, one elevation row is flown level (v_z = 0 whatever the
pitch: the row whose flown elevation is nearest zero), so that holding height never needs a
zig-zag between a climbing and a descending row (`level_row=False` for the plain grid). The
collector, its counterfactuals and the planner's exploring blocks draw random primitives
within the camera's field of view through `random_reference`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from depthkit.vehicle.camera import HFOV_DEG, VFOV_DEG
from depthkit.vehicle.dynamics import RobotState

__all__ = [
    "PrimitiveLibrary",
    "from_reference",
    "primitive_action",
    "random_reference",
    "sample_primitive",
    "to_reference",
]


def to_reference(action: np.ndarray, yaw: float) -> np.ndarray:
    """Action relative to a vehicle with heading `yaw` -> [v_ref in the world frame, yaw target]."""
    c, s = np.cos(yaw), np.sin(yaw)
    a = np.asarray(action, np.float64)
    return np.array([c * a[0] - s * a[1], s * a[0] + c * a[1], a[2], yaw + a[3]])


def from_reference(reference: np.ndarray, yaw: float | np.ndarray) -> np.ndarray:
    """[v_ref world, yaw target] -> the action relative to a vehicle with heading `yaw`.

    A primitive is held in the world frame, so re-expressed at each step its velocity turns
    with the vehicle and its steering angle shrinks as the yaw reaches the target.
    """
    r = np.asarray(reference, np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    delta = (r[..., 3] - yaw + np.pi) % (2 * np.pi) - np.pi
    return np.stack([c * r[..., 0] + s * r[..., 1], -s * r[..., 0] + c * r[..., 1], r[..., 2], delta], axis=-1).astype(
        np.float32
    )


def primitive_action(yaw: np.ndarray | float, elevation: np.ndarray | float, speed: np.ndarray | float) -> np.ndarray:
    """a = [v cosγ cosβ, v cosγ sinβ, v sinγ, δ = β] for yaw β, elevation γ, speed v."""
    b, g, v = np.broadcast_arrays(np.asarray(yaw, float), np.asarray(elevation, float), np.asarray(speed, float))
    return np.stack([v * np.cos(g) * np.cos(b), v * np.cos(g) * np.sin(b), v * np.sin(g), b], axis=-1).astype(
        np.float32
    )


@dataclass(frozen=True)
class PrimitiveLibrary:
    n_elevation: int = 8
    n_yaw: int = 32
    max_elevation_deg: float = 20.0
    hfov_deg: float = HFOV_DEG
    yaw_fraction: float = 0.45
    level_row: bool = True

    @property
    def size(self) -> int:
        return self.n_elevation * self.n_yaw

    def angles(self, pitch: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(yaw, elevation) of every primitive, elevation-major, in radians: the flown elevation."""
        e = np.radians(np.linspace(-self.max_elevation_deg, self.max_elevation_deg, self.n_elevation)) - pitch
        if self.level_row:
            e[int(np.argmin(np.abs(e)))] = 0.0
        half = np.radians(self.yaw_fraction * self.hfov_deg)
        y = np.linspace(-half, half, self.n_yaw)
        elev, yaw = np.meshgrid(e, y, indexing="ij")
        return yaw.ravel(), elev.ravel()

    def sequences(self, speed: float, horizon: int, pitch: float = 0.0) -> np.ndarray:
        """(N_MP, horizon, 4) action sequences at forward speed `speed`."""
        yaw, elev = self.angles(pitch)
        actions = primitive_action(yaw, elev, speed)
        return np.repeat(actions[:, None, :], horizon, axis=1)


def sample_primitive(
    rng: np.random.Generator,
    v_max: float,
    pitch: float = 0.0,
    hfov_deg: float = HFOV_DEG,
    vfov_deg: float = VFOV_DEG,
) -> np.ndarray:
    """A random action within the camera's field of view (yaw ±hfov/2, tilt ±vfov/2 less pitch)."""
    half_h, half_v = np.radians(hfov_deg / 2), np.radians(vfov_deg / 2)
    yaw = rng.uniform(-half_h, half_h)
    elevation = rng.uniform(-half_v, half_v) - pitch
    speed = rng.uniform(0.0, v_max)
    return primitive_action(yaw, elevation, speed)


def random_reference(
    rng: np.random.Generator, v_max: float, state: RobotState, hfov_deg: float = HFOV_DEG
) -> np.ndarray:
    """A random primitive seen from `state`, as a world-frame reference [v_ref, yaw target] to hold."""
    return to_reference(sample_primitive(rng, v_max, state.pitch, hfov_deg), state.yaw)
