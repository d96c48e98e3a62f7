"""Realistic synthetic depth frames, built from nothing.

Used by the demo, the benchmarks and the tests: smooth surfaces (a ground plane, walls,
boxes and spheres), thin rods, depth-dependent noise and stereo-like holes, so that
compression and resampling are measured on data that looks like a depth camera's, not on
zeros or white noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from depthkit.vehicle.camera import HFOV_DEG

__all__ = ["SyntheticFrame", "synthetic_frames"]


@dataclass(frozen=True)
class SyntheticFrame:
    depth_m: np.ndarray  # (H, W) float32 metres, 0 where invalid
    instances: np.ndarray  # (H, W) uint16, 0 = background
    thin_ids: tuple[int, ...]  # instance ids that are thin rods
    widths_m: dict[int, float]  # true cross-section per instance id


def _rays(height: int, width: int, fx: float) -> tuple[np.ndarray, np.ndarray]:
    cx, cy = (width - 1) / 2, (height - 1) / 2
    u = (np.arange(width, dtype=np.float32) - cx) / fx
    v = (np.arange(height, dtype=np.float32) - cy) / fx
    return np.meshgrid(u, v)


def synthetic_frames(
    n: int,
    height: int = 270,
    width: int = 480,
    *,
    fx: float | None = None,
    seed: int = 0,
    max_depth_m: float = 10.0,
    holes: bool = True,
) -> list[SyntheticFrame]:
    """Return `n` frames of a camera moving slowly through a cluttered room."""
    rng = np.random.default_rng(seed)
    fx = fx if fx is not None else width / (2 * np.tan(np.radians(HFOV_DEG) / 2))
    xs, ys = _rays(height, width, fx)
    frames: list[SyntheticFrame] = []
    n_rods = 3
    rods = [(rng.uniform(-1.5, 1.5), rng.uniform(2.0, 6.0), rng.uniform(0.01, 0.04)) for _ in range(n_rods)]
    boxes = [(rng.uniform(-2, 2), rng.uniform(-0.5, 1.0), rng.uniform(3, 8), rng.uniform(0.3, 1.0)) for _ in range(3)]
    for i in range(n):
        shift = 1.5 * np.sin(0.05 * i)  # the camera sways back and forth
        depth = np.full((height, width), np.inf, dtype=np.float32)
        inst = np.zeros((height, width), dtype=np.uint16)
        # back wall, tilted
        wall = (8.0 - 0.6 * xs - shift).astype(np.float32)
        depth = np.minimum(depth, wall)
        # ground plane 1.2 m below the camera: y = 1.2 -> z = 1.2 / v
        with np.errstate(divide="ignore"):
            ground = np.where(ys > 1e-3, 1.2 / np.maximum(ys, 1e-6), np.inf).astype(np.float32)
        depth = np.minimum(depth, ground)
        next_id = 1
        widths: dict[int, float] = {}
        for bx, by, bz, bs in boxes:
            z = bz - shift
            hit = (np.abs(xs * z - bx) < bs) & (np.abs(ys * z - by) < bs) & (z < depth)
            depth[hit] = z
            inst[hit] = next_id
            widths[next_id] = 2 * bs
            next_id += 1
        thin: list[int] = []
        for rx, rz, rw in rods:
            z = rz - shift
            # vertical rod: |x*z - rx| < rw/2, within the visible height
            hit = (np.abs(xs * z - rx) < rw / 2) & (z < depth)
            # make rods at least a pixel wide so they exist in the image
            col = round(rx / z * fx + (width - 1) / 2)
            if 0 <= col < width:
                hit[:, col] |= z < depth[:, col]
            depth[hit] = z
            inst[hit] = next_id
            widths[next_id] = rw
            thin.append(next_id)
            next_id += 1
        depth = np.minimum(depth, max_depth_m)
        clean = depth
        # stereo noise lives in disparity: Gaussian subpixel error, then the sensor's
        # 1/32-pixel disparity quantisation (RealSense-like baseline of 95 mm)
        fb = fx * 0.095
        disparity = fb / depth + rng.normal(0.0, 0.08, depth.shape).astype(np.float32)
        disparity = np.maximum(np.round(disparity * 32.0) / 32.0, 1.0 / 32.0)
        depth = (fb / disparity).astype(np.float32)
        if holes:
            # stereo shadow: background just left of a nearer surface is unseen by one camera
            shadow = np.zeros(depth.shape, dtype=bool)
            for k in range(1, 4):
                shadow[:, :-k] |= clean[:, :-k] > clean[:, k:] + 0.3
            speckle = rng.random(depth.shape) < 0.02 * (clean / max_depth_m) ** 2
            invalid = shadow | speckle
            invalid[:, : max(1, width // 40)] = True
            depth[invalid] = 0.0
            inst[invalid] = 0
        frames.append(SyntheticFrame(depth.astype(np.float32), inst, tuple(thin), widths))
    return frames
