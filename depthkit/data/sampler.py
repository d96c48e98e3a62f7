"""Shard-aware shuffling: random order, sequential reads.

Shuffle the zarr shards (blocks of 64 frames), then shuffle frames within a window of a
few blocks. Every frame is visited once per epoch, a block is decoded once, and batches
still mix frames from several recordings. `DistributedShardAwareSampler` gives each rank
its own blocks under ``torch.distributed``.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterator

import numpy as np
from torch.utils.data import Sampler

from depthkit.data.dataset import StoreDataset

__all__ = ["DistributedShardAwareSampler", "ShardAwareSampler", "block_order"]


def _blocks(dataset: StoreDataset) -> list[np.ndarray]:
    groups: dict[tuple[int, int], list[int]] = defaultdict(list)
    for i in range(len(dataset)):
        groups[dataset.block_of(i)].append(i)
    return [np.asarray(groups[k]) for k in sorted(groups)]


def block_order(blocks: list[np.ndarray], rng: np.random.Generator, window: int, shuffle: bool) -> list[int]:
    if not shuffle:
        return [int(i) for b in blocks for i in b]
    order = rng.permutation(len(blocks))
    out: list[int] = []
    for w in range(0, len(order), window):
        chunk = np.concatenate([blocks[k] for k in order[w : w + window]])
        out.extend(int(i) for i in rng.permutation(chunk))
    return out


def interleave(order: list[int], blocks_of: list[tuple[int, int]], streams: int, batch_size: int) -> list[int]:
    """Reorder so that batch b holds frames of stream b % streams only.

    DataLoader hands batch b to worker b % num_workers; with one stream per worker, each
    worker decodes only its own blocks instead of every worker decoding every block.
    """
    if streams <= 1:
        return order
    keys = sorted(set(blocks_of[i] for i in order))
    owner = {k: j % streams for j, k in enumerate(keys)}
    per_stream: list[list[int]] = [[] for _ in range(streams)]
    for i in order:
        per_stream[owner[blocks_of[i]]].append(i)
    batches = [[s[k : k + batch_size] for k in range(0, len(s), batch_size)] for s in per_stream]
    out: list[int] = []
    for r in range(max(len(b) for b in batches)):
        for b in batches:
            if r < len(b):
                out.extend(b[r])
    return out


class ShardAwareSampler(Sampler[int]):
    """Shard-aware shuffle; with `streams` = DataLoader workers, each worker owns its blocks."""

    def __init__(
        self,
        dataset: StoreDataset,
        *,
        window: int = 3,
        shuffle: bool = True,
        seed: int = 0,
        streams: int = 1,
        batch_size: int = 1,
    ) -> None:
        self.blocks = _blocks(dataset)
        self.n = len(dataset)
        self.window = max(1, window)
        self.shuffle = shuffle
        self.seed = seed
        self.epoch = 0
        self.streams = streams
        self.batch_size = batch_size
        self._block_of = [dataset.block_of(i) for i in range(len(dataset))]

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n

    def __iter__(self) -> Iterator[int]:
        rng = np.random.default_rng([self.seed, self.epoch])
        order = block_order(self.blocks, rng, self.window, self.shuffle)
        return iter(interleave(order, self._block_of, self.streams, self.batch_size))


class DistributedShardAwareSampler(Sampler[int]):
    """Blocks dealt to ranks after a shared shuffle; ranks padded to equal length.

    Each rank reads only its own blocks, shuffled within windows as `ShardAwareSampler`
    does, and with `streams` = DataLoader workers each worker only its own. Every rank
    yields the same number of frames, so all take the same number of steps.
    """

    def __init__(
        self,
        dataset: StoreDataset,
        *,
        num_replicas: int | None = None,
        rank: int | None = None,
        window: int = 3,
        shuffle: bool = True,
        seed: int = 0,
        streams: int = 1,
        batch_size: int = 1,
    ) -> None:
        if num_replicas is None or rank is None:
            import torch.distributed as dist

            num_replicas = dist.get_world_size() if num_replicas is None else num_replicas
            rank = dist.get_rank() if rank is None else rank
        self.blocks = _blocks(dataset)
        self.n = len(dataset)
        self.num_replicas = num_replicas
        self.rank = rank
        self.window = max(1, window)
        self.shuffle = shuffle
        self.seed = seed
        self.epoch = 0
        self.streams = streams
        self.batch_size = batch_size
        self._block_of = [dataset.block_of(i) for i in range(len(dataset))]

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _assignment(self) -> tuple[list[np.ndarray], int]:
        """This rank's blocks and the common per-rank length for the current epoch."""
        rng = np.random.default_rng([self.seed, self.epoch])
        order = rng.permutation(len(self.blocks)) if self.shuffle else np.arange(len(self.blocks))
        # next block to the rank with the fewest frames so far: loads differ by < one block
        mine: list[np.ndarray] = []
        load = np.zeros(self.num_replicas, dtype=np.int64)
        for k in order:
            r = int(np.argmin(load))
            load[r] += len(self.blocks[k])
            if r == self.rank:
                mine.append(self.blocks[k])
        return mine, int(load.max())

    def __len__(self) -> int:
        return self._assignment()[1]

    def __iter__(self) -> Iterator[int]:
        mine, length = self._assignment()
        local = block_order(mine, np.random.default_rng([self.seed, self.epoch, self.rank]), self.window, self.shuffle)
        if not local:  # more ranks than blocks
            local = [int(i) for b in self.blocks for i in b]
        while len(local) < length:  # pad by repeating, as DistributedSampler does
            local.extend(local[: length - len(local)])
        return iter(interleave(local[:length], self._block_of, self.streams, self.batch_size))
