"""What every real-depth ingester shares: which readings are valid and the far-depth rule
(ids and hashes: `depthkit.store.ids`; the store a task writes into: `depthkit.store.writable_store`)."""

from __future__ import annotations

from typing import Literal

import numpy as np

from depthkit.errors import InputError

__all__ = ["FAR_MODES", "Far", "apply_far", "check_far", "only_readings", "valid_depth"]

Far = Literal["clip", "invalid"]
FAR_MODES: tuple[Far, ...] = ("clip", "invalid")


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """Where a raw depth image holds a reading: above 0 and below the largest value of its type.

    Sensors write 0 where they see nothing and saturate at the type's largest value (65535 for
    16UC1) where they see nothing either; neither is a distance. Floats: NaN, inf, <= 0 and
    the largest finite float are no reading.
    """
    if np.issubdtype(depth.dtype, np.integer):
        return (depth > 0) & (depth < np.iinfo(depth.dtype).max)
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth) & (depth > 0) & (depth < np.finfo(depth.dtype).max)


def only_readings(depth: np.ndarray) -> np.ndarray:
    """`depth` with every pixel `valid_depth` rejects set to 0 (invalid everywhere downstream).

    Returns `depth` itself (no copy) where every pixel is a reading or 0 already.
    """
    if np.issubdtype(depth.dtype, np.integer):
        saturated = depth == np.iinfo(depth.dtype).max
        return np.where(saturated, depth.dtype.type(0), depth) if saturated.any() else depth
    ok = valid_depth(depth)
    return depth if ok.all() else np.where(ok, depth, depth.dtype.type(0))


def check_far(far: str) -> Far:
    """`far` if it is ``clip`` or ``invalid``; an `InputError` naming the option otherwise."""
    if far not in FAR_MODES:
        raise InputError(f"--far must be clip or invalid, got {far!r}")
    return far


def apply_far(depth_m: np.ndarray, max_depth_m: float, far: Far = "clip") -> np.ndarray:
    """Real depth readings beyond `max_depth_m`: clipped to it (``clip``) or left to be stored invalid.

    Beyond-range space is free space, and simulated frames see it as a valid `max_depth_m`;
    stored invalid, it reaches an encoder as 0, the nearest possible depth, which looks like an
    obstacle. The authors clip real depth to the maximum, hence the default. Only finite
    readings count: zeros, NaN and inf (no reading at all) stay invalid either way.
    """
    check_far(far)
    if far == "invalid":
        return depth_m
    with np.errstate(invalid="ignore"):
        beyond = np.isfinite(depth_m) & (depth_m > max_depth_m)
    if not beyond.any():
        return depth_m
    return np.where(beyond, np.asarray(max_depth_m, depth_m.dtype), depth_m)
