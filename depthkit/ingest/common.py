"""What every real-depth ingester shares: the far-depth rule (ids and hashes:
`depthkit.store.ids`; the store a task writes into: `depthkit.store.writable_store`)."""

from __future__ import annotations

from typing import Literal

import numpy as np

from depthkit.errors import InputError

__all__ = ["FAR_MODES", "Far", "apply_far", "check_far"]

Far = Literal["clip", "invalid"]
FAR_MODES: tuple[Far, ...] = ("clip", "invalid")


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
