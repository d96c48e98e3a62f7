"""What every ingester shares: the far-depth rule and the store a task writes into (ids and
hashes: `depthkit.store.ids`)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from depthkit.errors import InputError, StoreNotFoundError

if TYPE_CHECKING:
    from depthkit.store import Store, StoreMeta

__all__ = ["FAR_MODES", "Far", "apply_far", "check_far", "writable_store"]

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


def writable_store(path: str, meta: StoreMeta | None = None, storage_options: dict[str, Any] | None = None) -> Store:
    """The store at `path` opened for writing, else a new one (geometry `meta`, default without).

    What each parallel task calls where it runs: the client checked everything and opened
    or created the store first; a fresh local store still appears only with its first
    commit, and of several tasks creating it one does and the others use it.
    """
    from depthkit.store import create_store, open_store

    try:
        store = open_store(path, "a", storage_options)
    except StoreNotFoundError:
        geometry: dict[str, Any] = (
            {}
            if meta is None
            else {
                "height": meta.height,
                "width": meta.width,
                "depth_unit_m": meta.depth_unit_m,
                "max_depth_m": meta.max_depth_m,
            }
        )
        store = create_store(path, exist_ok=True, storage_options=storage_options, **geometry)
    store.require_writable()
    return store
