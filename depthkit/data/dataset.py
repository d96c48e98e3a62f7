"""PyTorch datasets over a store split and over an export.

Arrays are opened lazily in each process (nothing zarr-related crosses a fork or a pickle),
and whole zarr shards of 64 frames are fetched at once and kept, still compressed, in a
small cache, so a sampler that visits frames shard by shard (`ShardAwareSampler`) reads
each shard once per epoch. A frame is decoded only when its batch is built, into a buffer
that stays in the CPU cache while the frame is normalised and weighted.

Each item is a dict of tensors: ``depth`` (1,H,W) in [0, 1] with invalid pixels at
`INVALID_VALUE`, ``valid`` (1,H,W) bool, ``weight`` (1,H,W) the seVAE loss weights,
``instances`` (H,W) int32 (optional), ``index`` (shard number, frame) and ``flipped``.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, get_worker_info

from depthkit.data.errors import DataError
from depthkit.data.normalize import normalize_depth
from depthkit.data.splits import Side, load_split
from depthkit.label.weights import FrameWeigher, WeightConfig, thin_instance_ids
from depthkit.memory import keep_heap_flat
from depthkit.store import FRAMES_PER_SHARD, open_store
from depthkit.store.store import Store

__all__ = ["ExportDataset", "StoreDataset", "flip_item"]


def batch_tensor(shape: tuple[int, ...], dtype: torch.dtype, shared: bool) -> torch.Tensor:
    """An uninitialised tensor, in shared memory when `shared` (as default_collate does in workers)."""
    if not shared:
        return torch.empty(shape, dtype=dtype)
    numel = int(np.prod(shape))
    storage = torch.empty(0, dtype=dtype)._typed_storage()._new_shared(numel)
    return torch.empty(0, dtype=dtype).new(storage).view(shape)


def flip_item(item: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Mirror left-right: depth, valid, weights and instances together."""
    out = dict(item)
    for key in ("depth", "valid", "weight", "instances"):
        if key in out:
            out[key] = torch.flip(out[key], dims=(-1,))
    out["flipped"] = torch.tensor(not bool(item.get("flipped", False)))
    return out


class StoreDataset(Dataset[dict[str, torch.Tensor]]):
    """Frames of one side of a named split (or of the whole store with ``split=None``)."""

    def __init__(
        self,
        store: str | Path,
        split: str | None = "default",
        side: Side = "train",
        *,
        flip: bool = False,
        weights: WeightConfig | None = None,
        include_proposals: bool = False,
        with_instances: bool = False,
        cache_blocks: int = 4,
        shard_ids: list[str] | None = None,
        storage_options: dict[str, Any] | None = None,
    ) -> None:
        self.path = str(store)
        self.storage_options = dict(storage_options or {})  # how each worker reaches an object store
        self.flip = flip
        self.weights = weights or WeightConfig()
        self.include_proposals = include_proposals
        self.with_instances = with_instances
        self.cache_blocks = cache_blocks
        s = open_store(self.path, storage_options=self.storage_options)
        self.meta = s.meta
        if split is None:
            ids = shard_ids if shard_ids is not None else s.shard_ids()
            selection = [(sid, np.arange(s.shard(sid).n_frames)) for sid in ids]
        else:
            selection = load_split(s, split).frames(s, side)
        if not selection:
            raise DataError(f"{self.path}: split {split!r} has no {side} frames")
        self.shard_ids = [sid for sid, _ in selection]
        self.kinds = [s.shard(sid).kind for sid in self.shard_ids]
        self.refs = np.concatenate(
            [np.stack([np.full(len(f), k), f], axis=1) for k, (_, f) in enumerate(selection)]
        ).astype(np.int64)
        self._store: Store | None = None
        self._cache: OrderedDict[tuple[int, int], dict[str, Any]] = OrderedDict()
        self._thin: dict[int, list[np.ndarray]] = {}
        self._weigher = FrameWeigher(self.weights)
        self._scratch_depth = np.empty((self.meta.height, self.meta.width), np.uint16)
        self._scratch_inst = np.empty((self.meta.height, self.meta.width), np.uint16)

    def __len__(self) -> int:
        return len(self.refs)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_store"] = None  # reopened lazily in each worker
        state["_cache"] = OrderedDict()
        state["_thin"] = {}
        state["_weigher"] = FrameWeigher(self.weights)
        state["_scratch_depth"] = np.empty_like(self._scratch_depth)
        state["_scratch_inst"] = np.empty_like(self._scratch_inst)
        return state

    def worker_copy(self) -> StoreDataset:
        """A copy with its own store handle, caches and scratch space, for one loader thread."""
        clone = object.__new__(type(self))
        clone.__dict__.update(self.__getstate__())
        return clone

    def block_of(self, i: int) -> tuple[int, int]:
        shard, frame = self.refs[i]
        return int(shard), int(frame) // FRAMES_PER_SHARD

    def _open(self) -> Store:
        if self._store is None:
            keep_heap_flat()  # in each process that reads, DataLoader workers included
            self._store = open_store(self.path, storage_options=self.storage_options)
        return self._store

    def _thin_ids(self, shard_index: int) -> list[np.ndarray]:
        """Per frame of a shard, its thin instance ids; read once per shard and process."""
        hit = self._thin.get(shard_index)
        if hit is None:
            shard = self._open().shard(self.shard_ids[shard_index])
            hit = thin_instance_ids(shard.objects(), 0, shard.n_frames, include_proposals=self.include_proposals)
            self._thin[shard_index] = hit
        return hit

    def _block(self, shard_index: int, block: int) -> dict[str, Any]:
        key = (shard_index, block)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        shard = self._open().shard(self.shard_ids[shard_index])
        start = block * FRAMES_PER_SHARD
        thin = self._thin_ids(shard_index)[start : start + FRAMES_PER_SHARD]
        # the format guarantees depth == 0 exactly where a pixel is invalid, so the valid
        # mask comes from depth; instance maps are decoded only when something needs them
        names = ["depth", "instances"] if any(t.size for t in thin) or self.with_instances else ["depth"]
        entry: dict[str, Any] = shard.read_encoded_block(names, block)
        entry["thin"] = thin[: len(entry["depth"])]
        self._cache[key] = entry
        while len(self._cache) > self.cache_blocks:
            self._cache.popitem(last=False)
        return entry

    def gather(
        self, indices: list[int] | np.ndarray, generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """A whole batch at once, frame by frame into the batch's tensors.

        Each block is decoded once; each frame is normalised and weighted while it is in
        cache, straight into its row (in a DataLoader worker the rows live in shared memory,
        so handing the batch to the main process copies nothing). Flips are drawn from
        `generator` (torch's global one by default).
        """
        refs = self.refs[np.asarray(indices, dtype=np.int64)]
        n, h, w = len(refs), self.meta.height, self.meta.width
        shared = get_worker_info() is not None
        depth = batch_tensor((n, 1, h, w), torch.float32, shared)
        valid = batch_tensor((n, 1, h, w), torch.bool, shared)
        weight = batch_tensor((n, 1, h, w), torch.float32, shared)
        instances = batch_tensor((n, h, w), torch.int32, shared) if self.with_instances else None
        mirror = torch.rand(n, generator=generator) < 0.5 if self.flip else torch.zeros(n, dtype=torch.bool)
        d, v, wt = depth.numpy(), valid.numpy(), weight.numpy()
        flips = mirror.tolist()
        for i, (shard_index, frame) in enumerate(refs.tolist()):
            entry = self._block(shard_index, frame // FRAMES_PER_SHARD)
            j = frame % FRAMES_PER_SHARD
            thin = entry["thin"][j]
            units = entry["depth"].decode(j, self._scratch_depth)
            inst = None
            if instances is not None or thin.size:  # the map is decoded only when something uses it
                inst = entry["instances"].decode(j, self._scratch_inst)
            if flips[i]:
                units = units[:, ::-1]
                inst = inst[:, ::-1] if inst is not None else None
            np.greater(units, 0, out=v[i, 0])
            normalize_depth(units, v[i, 0], self.meta.depth_unit_m, self.meta.max_depth_m, out=d[i, 0])
            if thin.size and inst is not None:
                self._weigher(inst, thin, wt[i, 0])
            else:
                wt[i, 0].fill(1.0)
            if instances is not None and inst is not None:
                instances[i] = torch.from_numpy(inst.astype(np.int32))
        batch = {
            "depth": depth,
            "valid": valid,
            "weight": weight,
            "index": torch.from_numpy(refs.copy()),
            "flipped": mirror,
        }
        if instances is not None:
            batch["instances"] = instances
        return batch

    def __getitems__(self, indices: list[int]) -> dict[str, torch.Tensor]:
        """Batched fetching for DataLoader (use `collate_batch` as its ``collate_fn``)."""
        return self.gather(indices)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[0] for k, v in self.gather([i]).items()}


def collate_batch(batch: Any) -> Any:
    """collate_fn for datasets whose ``__getitems__`` already returns a stacked batch."""
    if isinstance(batch, dict):
        return batch
    from torch.utils.data import default_collate

    return default_collate(batch)


class ExportDataset(Dataset[dict[str, torch.Tensor]]):
    """Rows of an export (HDF5 file or zarr group) written by `depthkit export`."""

    def __init__(self, path: str | Path, *, flip: bool = False) -> None:
        from depthkit.data.export import open_export

        self.path = str(path)
        self.flip = flip
        with open_export(self.path) as ex:
            self.n = ex.n
            self.attrs = ex.attrs
        self._ex: Any = None

    def __len__(self) -> int:
        return self.n

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_ex"] = None
        return state

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        from depthkit.data.export import open_export

        if self._ex is None:
            self._ex = open_export(self.path)
        row = self._ex.row(i)
        valid = row["valid"].astype(bool)
        if row["depth"].dtype == np.uint16:
            depth = normalize_depth(row["depth"], valid, self.attrs["depth_unit_m"], self.attrs["max_depth_m"])
        else:
            depth = np.where(valid, np.clip(row["depth"] / self.attrs["max_depth_m"], 0, 1), 0.0).astype(np.float32)
        item = {
            "depth": torch.from_numpy(depth)[None],
            "valid": torch.from_numpy(valid)[None],
            "weight": torch.from_numpy(row["weight"].astype(np.float32))[None],
            "instances": torch.from_numpy(row["instances"].astype(np.int32)),
            "index": torch.from_numpy(row["index"].astype(np.int64)),
            "flipped": torch.tensor(False),
        }
        if self.flip and bool(torch.rand(()) < 0.5):
            item = flip_item(item)
        return item
