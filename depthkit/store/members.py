"""A shard's members as readers may trust them: metadata that parses, arrays that fit.

zarr lists a group's members by parsing every member's ``zarr.json`` deep inside its
listing, so one file that is not JSON becomes a traceback far from its name; here each
member is opened by name and such a file is a `StoreError` naming it. `shape_problem` says
where an array disagrees with the format or with its shard's ``n_frames``, which readers
check before they read a frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import zarr
from zarr.core.sync import sync

from depthkit.errors import StoreError
from depthkit.store import format as fmt

__all__ = ["child_names", "native_dtype", "open_member", "shape_problem"]


def child_names(group: zarr.Group) -> list[str]:
    """Names of the entries under `group`, its ``zarr.json`` left out; no metadata is parsed."""

    async def names() -> list[str]:
        prefix = group.path.rstrip("/") + "/" if group.path else ""
        return [name.rstrip("/") async for name in group.store.list_dir(prefix)]

    return sorted(n for n in sync(names()) if n != "zarr.json")


def open_member(group: zarr.Group, name: str, where: str) -> zarr.Array | zarr.Group | None:
    """Member `name` of `group`, None if nothing zarr knows is there.

    Metadata that does not parse is a `StoreError` naming its file (`where` names `group`),
    where zarr would raise from deep inside a listing.
    """
    try:
        member = group[name]
    except KeyError:
        key = f"{group.path}/{name}/zarr.json" if group.path else f"{name}/zarr.json"
        if sync(group.store.exists(key)):
            raise StoreError(f"{where}/{name}/zarr.json: not zarr metadata") from None
        return None
    except (ValueError, TypeError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise StoreError(f"{where}/{name}/zarr.json: not valid zarr metadata ({reason})") from None
    return member


def native_dtype(arr: zarr.Array) -> np.dtype[Any]:
    dtype: Any = arr.dtype
    return np.dtype(dtype.to_native_dtype() if hasattr(dtype, "to_native_dtype") else dtype)


def shape_problem(name: str, arr: zarr.Array, n: int, height: int, width: int) -> str | None:
    """What is wrong with array `name` of a shard of `n` frames, by the format; None if nothing."""
    native = native_dtype(arr)
    shape = tuple(arr.shape)
    expected: tuple[str, tuple[int, ...]] | None = None
    if name in fmt.FRAME_ARRAYS:
        kind, trailing = fmt.FRAME_ARRAYS[name]
        expected = (kind, (n, height, width, *trailing))
    elif name == "timestamp_ns":
        expected = ("int64", (n,))
    elif name in (fmt.LATENT_MU, fmt.LATENT_MU_FLIPPED) and arr.ndim == 2:
        expected = ("float32", (n, shape[1]))
    if expected is not None:
        if native != np.dtype(expected[0]):
            return f"{name} is {native}, expected {expected[0]} (arrays swapped or replaced?)"
        if shape != expected[1]:
            return f"{name} has shape {shape}, expected {expected[1]} for the n_frames {n} its attributes say"
        return None
    if not shape or shape[0] != n:
        return f"{name} has shape {shape}, expected {n} rows for the n_frames {n} its attributes say"
    return None
