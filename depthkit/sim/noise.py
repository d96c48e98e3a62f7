"""Optional sensor realism for simulated frames, after a stereo depth camera (D455-like).

Three effects, each seeded: depth noise that grows with depth squared (stereo: sigma_z =
z^2 * sigma_disparity / (fx * baseline)), invalid pixels in the stereo shadow beside
foreground edges (points the second camera cannot see), and thin-obstacle pixels dropped
in blotches, more often the farther they are, as real stereo matchers lose narrow objects.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

__all__ = ["SensorNoise", "apply_sensor_noise", "stereo_shadow"]


@dataclass(frozen=True)
class SensorNoise:
    baseline_m: float = 0.095
    disparity_sigma_px: float = 0.08
    max_shadow_px: int = 48
    thin_drop_at_1m: float = 0.05
    thin_drop_per_m: float = 0.06
    blotch_px: int = 4


def stereo_shadow(depth_m: np.ndarray, fx: float, baseline_m: float, max_px: int) -> np.ndarray:
    """Pixels seen by this (left) camera but hidden from a camera `baseline_m` to its right."""
    disp = fx * baseline_m / np.maximum(depth_m, 1e-3)
    h, w = disp.shape
    hidden = np.zeros((h, w), dtype=bool)
    for k in range(1, min(max_px, w - 1) + 1):
        # a pixel k columns to the right with k more pixels of disparity covers this one
        hidden[:, :-k] |= disp[:, k:] - disp[:, :-k] >= k
    return hidden


def apply_sensor_noise(
    depth_m: np.ndarray,
    ids: np.ndarray,
    fx: float,
    thin_ids: Iterable[int],
    rng: np.random.Generator,
    max_depth_m: float,
    params: SensorNoise = SensorNoise(),
) -> tuple[np.ndarray, np.ndarray]:
    """(noisy depth float32, valid mask): a rendered frame as a stereo camera might report it."""
    h, w = depth_m.shape
    in_range = depth_m < max_depth_m
    sigma = depth_m * depth_m * (params.disparity_sigma_px / (fx * params.baseline_m))
    noisy = np.where(in_range, depth_m + rng.standard_normal((h, w), dtype=np.float32) * sigma, depth_m)
    valid = ~stereo_shadow(depth_m, fx, params.baseline_m, params.max_shadow_px)
    thin = np.isin(ids, np.fromiter(thin_ids, dtype=np.int64))
    if thin.any():
        b = params.blotch_px
        field = rng.random((h // b + 1, w // b + 1), dtype=np.float32)
        field = np.repeat(np.repeat(field, b, axis=0), b, axis=1)[:h, :w]
        p_drop = np.clip(params.thin_drop_at_1m + params.thin_drop_per_m * (depth_m - 1.0), 0.0, 0.95)
        valid &= ~(thin & (field < p_drop))
    valid &= noisy > 0
    return np.clip(noisy, 0.0, max_depth_m).astype(np.float32), valid
