"""Training frames held in memory at the model's input size (``train sevae --cache``).

A stored 270x480 frame costs the loader about 3 ms of CPU to decode, check, normalise, weigh
and hand over, and the trainer then resamples it to the model's size: at 135x240 on a 2-core
CPU that is about as much as the bf16 training step spends on the frame, every epoch. The
cache pays it once: each frame is read and brought to the input size (the rule of
`depthkit.models.input`) before the first epoch, and batches are then cut from memory. It
needs H x W x 9 bytes per frame (depth and weights float32, valid bool): 2.4 GB for 8,200
frames at 135x240, refused with the figure when the machine has not that much free; filling
it keeps the process's heap flat (`depthkit.memory`), so that is about all it adds.

Each epoch visits every frame once in an order drawn from (seed, epoch); under torchrun every
process keeps the whole side and takes its own share of that order. ``flip`` mirrors each
frame at random at the input size.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from typing import Protocol

import numpy as np
import torch

from depthkit.data.dataset import StoreDataset
from depthkit.errors import InputError
from depthkit.memory import keep_heap_flat
from depthkit.models.input import Batch, resize_input

__all__ = ["Batches", "CachedEpoch", "InputCache", "available_memory"]

BYTES_PER_PIXEL = 9  # depth float32 + weight float32 + valid bool


class Batches(Protocol):
    """What the training loop needs of a loader: batches, and how many there are."""

    def __len__(self) -> int: ...

    def __iter__(self) -> Iterator[Batch]: ...


def available_memory() -> int:
    """Bytes this machine can still give (MemAvailable), or a very large number when unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (OSError, ValueError):
        return 1 << 62


class InputCache:
    """Every frame of `dataset` at `size`, as the trainer's input; `epoch` gives its batches."""

    def __init__(
        self,
        dataset: StoreDataset,
        size: tuple[int, int],
        *,
        read_batch: int = 64,
        memory_share: float = 0.8,
        on_read: Callable[[int], None] | None = None,
    ) -> None:
        if dataset.flip:
            raise InputError("the cache holds frames as stored; flips are drawn per epoch (pass flip=False)")
        n, (h, w) = len(dataset), size
        need = n * h * w * BYTES_PER_PIXEL
        free = available_memory()
        if need > memory_share * free:
            raise InputError(
                f"{dataset.path}: --cache needs {need / 1e9:.1f} GB for {n} frames at {h}x{w}, "
                f"{free / 1e9:.1f} GB is free; train without --cache or at a smaller --size"
            )
        keep_heap_flat()
        self.size = (h, w)
        self.depth = torch.empty((n, 1, h, w), dtype=torch.float32)
        self.valid = torch.empty((n, 1, h, w), dtype=torch.bool)
        self.weight = torch.empty((n, 1, h, w), dtype=torch.float32)
        for start in range(0, n, read_batch):  # in store order: each stored block is decoded once
            stop = min(start + read_batch, n)
            b = dataset.gather(np.arange(start, stop))
            d, v, wt = resize_input(b["depth"], b["valid"], b["weight"], self.size)
            self.depth[start:stop], self.valid[start:stop], self.weight[start:stop] = d, v, wt
            if on_read is not None:
                on_read(stop - start)

    def __len__(self) -> int:
        return int(self.depth.shape[0])

    def epoch(
        self, batch_size: int, *, seed: int, epoch: int, rank: int = 0, world: int = 1, flip: bool = False
    ) -> CachedEpoch:
        """This process's batches of one epoch (the same order in every process, its own share)."""
        g = torch.Generator().manual_seed(int(np.random.SeedSequence([seed, epoch]).generate_state(1)[0]))
        order = torch.randperm(len(self), generator=g)
        if world > 1:  # equal shares, as DistributedSampler with drop_last
            order = order[: len(order) // world * world][rank::world]
        mirror = torch.rand(len(order), generator=g) < 0.5 if flip else None
        return CachedEpoch(self, order, batch_size, mirror)


class CachedEpoch:
    """An iterable of batches with a length, what the training loop needs of a loader."""

    def __init__(self, cache: InputCache, order: torch.Tensor, batch_size: int, mirror: torch.Tensor | None) -> None:
        if batch_size < 1:
            raise InputError(f"batch size must be positive, got {batch_size}")
        self.cache, self.order, self.batch_size, self.mirror = cache, order, batch_size, mirror

    def __len__(self) -> int:
        return (len(self.order) + self.batch_size - 1) // self.batch_size

    def __iter__(self) -> Iterator[Batch]:
        c = self.cache
        for start in range(0, len(self.order), self.batch_size):
            idx = self.order[start : start + self.batch_size]
            batch = {"depth": c.depth[idx], "valid": c.valid[idx], "weight": c.weight[idx], "index": idx}
            if self.mirror is not None:
                m = self.mirror[start : start + self.batch_size]
                for key in ("depth", "valid", "weight"):
                    batch[key][m] = batch[key][m].flip(-1)
                batch["flipped"] = m
            yield batch
