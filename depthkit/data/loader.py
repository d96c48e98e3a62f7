"""DataLoaders that are safe with zarr and several workers, in one process or under DDP."""

from __future__ import annotations

from torch.utils.data import DataLoader

from depthkit.data.dataset import StoreDataset, collate_batch
from depthkit.data.sampler import DistributedShardAwareSampler, ShardAwareSampler

__all__ = ["make_loader"]


def make_loader(
    dataset: StoreDataset,
    *,
    batch_size: int = 64,
    workers: int = 2,
    shuffle: bool = True,
    seed: int = 0,
    distributed: bool = False,
    drop_last: bool = False,
) -> DataLoader:
    """A DataLoader with a shard-aware sampler and a start method that zarr survives.

    zarr runs an event-loop thread; a forked child inherits its locks but not the thread
    and can deadlock, so workers start with ``forkserver``. The sampler window (3 blocks)
    stays below the dataset's block cache (4), so each block is decoded once per epoch.
    """
    sampler: ShardAwareSampler | DistributedShardAwareSampler
    if distributed:
        sampler = DistributedShardAwareSampler(dataset, shuffle=shuffle, seed=seed)
    else:
        sampler = ShardAwareSampler(dataset, shuffle=shuffle, seed=seed, streams=max(workers, 1), batch_size=batch_size)
    return DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=workers,
        multiprocessing_context="forkserver" if workers > 0 else None,
        persistent_workers=workers > 0,
        prefetch_factor=4 if workers > 0 else None,
        drop_last=drop_last,
        collate_fn=collate_batch,
    )
