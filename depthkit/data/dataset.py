"""PyTorch datasets over a store split and over an export.

Arrays are opened lazily in each process (nothing zarr-related crosses a fork or a pickle),
and whole zarr shards of 64 frames are decoded at once and kept in a small cache, so a
sampler that visits frames shard by shard (`ShardAwareSampler`) reads each shard once per
epoch. Each item is a dict of tensors: ``depth`` (1,H,W) in [0, 1] with invalid pixels at
`INVALID_VALUE`, ``valid`` (1,H,W) bool, ``weight`` (1,H,W) the seVAE loss weights,
``instances`` (H,W) int32 (optional), ``index`` (shard number, frame) and ``flipped``.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from depthkit.data.errors import DataError
from depthkit.data.normalize import normalize_depth
from depthkit.data.splits import Side, load_split
from depthkit.label.weights import PROPOSED_LABEL, WeightConfig, thin_weights
from depthkit.store import FRAMES_PER_SHARD, open_store
from depthkit.store.store import Store

__all__ = ["ExportDataset", "StoreDataset", "flip_item"]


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
    ) -> None:
        self.path = str(store)
        self.flip = flip
        self.weights = weights or WeightConfig()
        self.include_proposals = include_proposals
        self.with_instances = with_instances
        self.cache_blocks = cache_blocks
        s = open_store(self.path)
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

    def __len__(self) -> int:
        return len(self.refs)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_store"] = None  # reopened lazily in each worker
        state["_cache"] = OrderedDict()
        return state

    def block_of(self, i: int) -> tuple[int, int]:
        shard, frame = self.refs[i]
        return int(shard), int(frame) // FRAMES_PER_SHARD

    def _open(self) -> Store:
        if self._store is None:
            self._store = open_store(self.path)
        return self._store

    def _block(self, shard_index: int, block: int) -> dict[str, Any]:
        key = (shard_index, block)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        shard = self._open().shard(self.shard_ids[shard_index])
        # the format guarantees depth == 0 exactly where a pixel is invalid, so the valid
        # mask comes from depth instead of being decoded a second time
        arrays = shard.read_block(["depth", "instances"], block)
        arrays["valid"] = arrays["depth"] > 0
        obj = shard.objects()
        start = block * FRAMES_PER_SHARD
        is_thin = obj["thin"].astype(bool)
        if self.include_proposals:
            is_thin |= obj["label"].astype(str) == PROPOSED_LABEL
        frames = obj["frame"][is_thin]
        ids = obj["instance"][is_thin]
        thin = [ids[frames == start + j] for j in range(len(arrays["depth"]))]
        entry = {**arrays, "thin": thin}
        self._cache[key] = entry
        while len(self._cache) > self.cache_blocks:
            self._cache.popitem(last=False)
        return entry

    def gather(self, indices: list[int] | np.ndarray) -> dict[str, torch.Tensor]:
        """A whole batch at once: each block decoded once, weights and normalisation vectorised."""
        refs = self.refs[np.asarray(indices, dtype=np.int64)]
        keys = refs[:, 0] * 1_000_000 + refs[:, 1] // FRAMES_PER_SHARD
        if (keys == keys[0]).all():  # the usual case with the shard-aware sampler: one block, no loop
            entry = self._block(int(refs[0, 0]), int(refs[0, 1]) // FRAMES_PER_SHARD)
            js = refs[:, 1] % FRAMES_PER_SHARD
            units, valid, inst = entry["depth"][js], entry["valid"][js], entry["instances"][js]
            thin = [entry["thin"][j] for j in js]
        else:
            parts = []
            for shard_index, frame in refs:
                entry = self._block(int(shard_index), int(frame) // FRAMES_PER_SHARD)
                parts.append((entry, int(frame) % FRAMES_PER_SHARD))
            units = np.stack([e["depth"][j] for e, j in parts])
            valid = np.stack([e["valid"][j] for e, j in parts])
            inst = np.stack([e["instances"][j] for e, j in parts])
            thin = [e["thin"][j] for e, j in parts]
        n = len(refs)
        cfg = self.weights
        weight = thin_weights(inst, thin, w_const=cfg.w_const, nu_min=cfg.nu_min, p_min=cfg.p_min)
        batch = {
            "depth": torch.from_numpy(normalize_depth(units, valid, self.meta.depth_unit_m, self.meta.max_depth_m))[
                :, None
            ],
            "valid": torch.from_numpy(valid)[:, None],
            "weight": torch.from_numpy(weight)[:, None],
            "index": torch.from_numpy(refs.copy()),
            "flipped": torch.zeros(n, dtype=torch.bool),
        }
        if self.with_instances:
            batch["instances"] = torch.from_numpy(inst.astype(np.int32))
        if self.flip:
            mirror = torch.rand(n) < 0.5
            if mirror.any():
                for key in ("depth", "valid", "weight", "instances"):
                    if key in batch:
                        batch[key][mirror] = torch.flip(batch[key][mirror], dims=(-1,))
                batch["flipped"] = mirror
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
