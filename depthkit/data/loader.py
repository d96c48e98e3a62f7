"""Batches for training: DataLoader worker processes, or threads in the training process.

Two ways to run `workers` in parallel, both with the shard-aware sampler:

- ``backend="process"`` (default): a torch DataLoader with worker processes started by
  ``forkserver`` (zarr runs an event-loop thread; a forked child inherits its locks but not
  the thread and can deadlock). Batches are built in shared memory and handed over as is.
  Training loops keep the GIL for themselves, so this is the choice for training.
- ``backend="thread"``: threads in this process, each with its own copy of the dataset.
  Decoding and the numpy work release the GIL and batches never cross a process boundary,
  and nothing starts up; good where the calling thread mostly waits (encoding, exporting,
  evaluation). Flips come from a generator seeded per batch, so a run repeats exactly
  whatever the thread timing.

Either way batch k goes to worker k mod `workers`, and the sampler gives each worker its
own blocks, so each block is decoded once per epoch (the window of 3 blocks stays below the
dataset's block cache of 4).
"""

from __future__ import annotations

import contextlib
import os
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Literal, Protocol

import torch
from torch.utils.data import BatchSampler, DataLoader, Sampler

from depthkit.data.dataset import StoreDataset, collate_batch
from depthkit.data.errors import DataError
from depthkit.data.sampler import DistributedShardAwareSampler, ShardAwareSampler
from depthkit.errors import DepthkitError

__all__ = ["Backend", "BatchDataset", "StoreLoader", "ThreadLoader", "make_loader"]

Backend = Literal["thread", "process"]
WORKER_NICENESS = 19
Batch = dict[str, torch.Tensor]


class BatchDataset(Protocol):
    """What a `ThreadLoader` needs of a dataset (`StoreDataset` has it)."""

    def __len__(self) -> int: ...

    def gather(self, indices: list[int], generator: torch.Generator | None = None) -> Batch: ...

    def worker_copy(self) -> BatchDataset: ...


class ThreadLoader(Iterable[Batch]):
    """Batches of a dataset built by `workers` threads, in sampler order."""

    def __init__(
        self,
        dataset: BatchDataset,
        sampler: Sampler[int],
        *,
        batch_size: int,
        workers: int,
        drop_last: bool = False,
        prefetch: int = 2,
        pin_memory: bool = False,
    ) -> None:
        if workers < 1:
            raise DataError(f"a thread loader needs at least one worker, got {workers}")
        self.dataset = dataset
        self.sampler = sampler
        self.batch_size = batch_size
        self.workers = workers
        self.prefetch = prefetch
        self.pin_memory = pin_memory
        self.batch_sampler = BatchSampler(sampler, batch_size, drop_last)

    def __len__(self) -> int:
        return len(self.batch_sampler)

    def __iter__(self) -> Iterator[Batch]:
        # one seed per epoch from torch's RNG (as DataLoader draws its base seed), one
        # generator per batch from it: flips do not depend on which thread ran first
        base_seed = int(torch.empty((), dtype=torch.int64).random_().item())
        copies = [self.dataset.worker_copy() for _ in range(self.workers)]
        pools = [ThreadPoolExecutor(1, thread_name_prefix=f"depthkit-loader-{k}") for k in range(self.workers)]
        pending: deque[Future[Batch]] = deque()
        batches = enumerate(self.batch_sampler)

        def submit() -> bool:
            step = next(batches, None)
            if step is None:
                return False
            k, indices = step
            w = k % self.workers
            pending.append(pools[w].submit(self._build, copies[w], indices, base_seed + k))
            return True

        try:
            for _ in range(self.workers * self.prefetch):
                if not submit():
                    break
            while pending:
                batch = pending.popleft().result()
                submit()
                yield batch
        finally:
            for f in pending:
                f.cancel()
            for pool in pools:
                pool.shutdown(wait=True)

    def _build(self, dataset: BatchDataset, indices: list[int], seed: int) -> Batch:
        batch = dataset.gather(indices, generator=torch.Generator().manual_seed(seed))
        if self.pin_memory:
            batch = {k: v.pin_memory() for k, v in batch.items()}
        return batch


class StoreLoader(DataLoader[Batch]):
    """A DataLoader whose workers' user errors arrive as they were raised, in one line.

    torch re-raises a worker's exception with its whole traceback as the message; a
    damaged frame should read as it did in the worker (store, shard, array and frame).
    """

    def __iter__(self) -> Iterator[Batch]:  # type: ignore[override]
        batches = super().__iter__()
        while True:
            try:
                batch = next(batches)
            except StopIteration:
                return
            except DepthkitError as exc:
                raise type(exc)(_worker_message(exc)) from None
            yield batch


def _worker_message(exc: BaseException) -> str:
    """The original one-line message inside torch's "Caught X in DataLoader worker" text."""
    lines = [ln for ln in str(exc).splitlines() if ln.strip()]
    if len(lines) < 2 or not lines[0].startswith("Caught "):
        return str(exc)
    last = lines[-1]
    prefix = f"{type(exc).__module__}.{type(exc).__name__}: "
    return last.removeprefix(prefix)


def make_loader(
    dataset: StoreDataset,
    *,
    batch_size: int = 64,
    workers: int = 2,
    shuffle: bool = True,
    seed: int = 0,
    epoch: int = 0,
    distributed: bool = False,
    drop_last: bool = False,
    backend: Backend = "process",
    pin_memory: bool = False,
) -> ThreadLoader | DataLoader[Batch]:
    """Shuffled (or ordered) batches of `dataset`, shard-aware, in one process or under DDP.

    The shuffle follows (`seed`, `epoch`). ``workers=0`` builds batches in the calling
    thread (a plain DataLoader).
    """
    if backend not in ("thread", "process"):
        raise DataError(f"unknown loader backend {backend!r} (thread or process)")
    sampler: ShardAwareSampler | DistributedShardAwareSampler
    if distributed:
        sampler = DistributedShardAwareSampler(
            dataset, shuffle=shuffle, seed=seed, streams=max(workers, 1), batch_size=batch_size
        )
    else:
        sampler = ShardAwareSampler(dataset, shuffle=shuffle, seed=seed, streams=max(workers, 1), batch_size=batch_size)
    sampler.set_epoch(epoch)
    if workers > 0 and backend == "thread":
        return ThreadLoader(
            dataset, sampler, batch_size=batch_size, workers=workers, drop_last=drop_last, pin_memory=pin_memory
        )
    return StoreLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=workers,
        multiprocessing_context="forkserver" if workers > 0 else None,
        persistent_workers=workers > 0,
        prefetch_factor=4 if workers > 0 else None,
        drop_last=drop_last,
        collate_fn=collate_batch,
        pin_memory=pin_memory,
        worker_init_fn=_yield_to_training if workers > 0 else None,
    )


def _yield_to_training(worker_id: int) -> None:
    """Lower a worker's CPU priority: short bursts of decoding then preempt the training
    process's compute threads less (one stalled thread stalls a whole parallel kernel)."""
    with contextlib.suppress(OSError):  # not allowed here: keep the default priority
        os.nice(WORKER_NICENESS)
