"""Replacing a committed shard's labels (``instances`` and ``objects``) atomically.

The shard is rebuilt in ``.staging/``: every file of the arrays that stay the same is
hard-linked (copied where links are not possible), the label arrays are written anew, the
shard's ``labeled`` attribute is updated, and the result replaces the shard by the store's
atomic publish. Readers see either the old labels or the new ones; an interrupted rewrite
leaves the old labels and an invisible staging folder. Linked files are never written to:
every file this module changes is a fresh file in the staging folder. On an object store
the new label arrays are built in the shard's rewrite lease and then swapped in
(`depthkit.store.staging.rewrite_shard`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import zarr

from depthkit.errors import StoreError
from depthkit.store import format as fmt
from depthkit.store.blocks import write_block
from depthkit.store.schema import validate
from depthkit.store.staging import rewrite_shard
from depthkit.store.store import Store
from depthkit.store.writer import FRAME_CODEC, write_objects

__all__ = ["BlockRelabel", "rewrite_labels"]

# (block index, that block's current instance maps) -> its new instance maps
BlockRelabel = Callable[[int, np.ndarray], np.ndarray]


def _read(shard: Any, name: str, block: int, lo: int, hi: int, per: int) -> np.ndarray:
    """Frames [lo, hi) of an array, a whole zarr shard at once where the layouts agree."""
    arr = shard.array(name)
    if arr.shards is not None and int(arr.shards[0]) == per:
        return np.asarray(shard.read_block([name], block)[name])
    return np.asarray(shard.read([name], lo, hi)[name])


def _write_instances(shard: Any, group: zarr.Group, new: np.ndarray | BlockRelabel) -> None:
    """Write the new ``instances`` array block by block (64 frames), cleared where depth is invalid."""
    old = shard.array("instances") if shard.has("instances") else None
    n, h, w = shard.n_frames, shard.store.meta.height, shard.store.meta.width
    shards = old.shards if old is not None and old.shards is not None else (fmt.FRAMES_PER_SHARD, h, w)
    compressors: Any = old.compressors if old is not None and old.compressors else FRAME_CODEC
    arr = group.create_array(
        "instances",
        shape=(n, h, w),
        chunks=(1, h, w),
        shards=shards,
        dtype="uint16",
        compressors=compressors,
        fill_value=0,
        dimension_names=("frame", "y", "x"),
    )
    per = int(shards[0])
    for block in range(-(-n // per)):
        lo, hi = block * per, min((block + 1) * per, n)
        if callable(new):
            if old is None:
                current = np.zeros((hi - lo, h, w), np.uint16)
            else:
                current = _read(shard, "instances", block, lo, hi, per)
            frames = np.asarray(new(block, current))
        else:
            frames = new[lo:hi]
        if frames.shape != (hi - lo, h, w):
            raise StoreError(
                f"{shard.store.path}/shards/{shard.id}: new instances of frames {lo}..{hi - 1} "
                f"are {frames.shape}, expected {(hi - lo, h, w)}"
            )
        valid = _read(shard, "valid", block, lo, hi, per)
        write_block(arr, block, np.where(valid, frames, 0).astype(np.uint16))


def rewrite_labels(
    store: Store,
    shard_id: str,
    *,
    objects: dict[str, Any] | Callable[[], dict[str, Any]],
    instances: np.ndarray | BlockRelabel | None = None,
) -> None:
    """Replace the objects table (and, when given, the instance maps) of a committed shard.

    `instances` is the whole (n_frames, H, W) array, or a function that maps each block of
    64 frames to its new maps (so that long recordings need not sit in memory at once).
    Ids where depth is invalid are cleared, as the writer does. The shard's ``labeled``
    attribute becomes whether any object is thin. `objects` may be a function, called after
    the instance maps are written (when the maps' function gathers the table's rows).
    """
    store.require_writable()
    shard = store.shard(shard_id)
    h, w = store.meta.height, store.meta.width
    if isinstance(instances, np.ndarray) and instances.shape != (shard.n_frames, h, w):
        raise StoreError(
            f"{store.path}/shards/{shard_id}: instances {instances.shape} do not match {(shard.n_frames, h, w)}"
        )
    replaced = {"objects"} | ({"instances"} if instances is not None else set())
    with rewrite_shard(store, shard_id, replaced, "relabel") as rewrite:
        if instances is not None:
            _write_instances(shard, rewrite.group, instances)
        table = objects() if callable(objects) else objects
        write_objects(rewrite.group, table)
        attrs = dict(shard.attrs)
        attrs["labeled"] = bool(np.asarray(table["thin"], dtype=bool).any())
        validate(attrs, "store.schema.json", "shard", f"{store.path}/shards/{shard_id}")
        rewrite.attrs = attrs
