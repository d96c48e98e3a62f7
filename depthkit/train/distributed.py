"""Several training processes under ``torchrun``: one rank, one device, one share of each batch.

``torchrun --nproc-per-node N -m depthkit train ...`` (or ``depthkit train ... --nproc N``)
starts N copies of a trainer with ``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK`` set.
`process_group` joins them (NCCL where CUDA is there, gloo on CPUs) and leaves on the way
out. Every rank computes and takes the same decisions (the same checks, the same number of
steps); rank 0 alone writes files.

``batch`` in a trainer's config is the global batch: the frames (or datapoints) of one
optimiser step over all processes. Each rank takes its share, and its loss is weighted by
that share, so DDP's gradient mean is the gradient of the global batch's mean loss whatever
the split: a run's config means the same optimisation at any process count.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from depthkit.errors import InputError

# the largest learning rate torch's optimisers take (float32), past which they raise
MAX_LR = float(np.finfo(np.float32).max)

__all__ = ["MAX_LR", "Ranks", "is_main_process", "process_group", "relaunch", "torchrun_argv"]


@dataclass(frozen=True)
class Ranks:
    """This process's place among the training processes (rank 0 of 1 without torchrun)."""

    rank: int
    world: int
    local_rank: int
    device: torch.device

    @property
    def distributed(self) -> bool:
        return self.world > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def barrier(self) -> None:
        """Wait for every rank (rank 0 has written what the others read next, say)."""
        if self.distributed:
            dist.barrier()

    def local_batch(self, batch: int, what: str = "--batch") -> int:
        """This rank's share of a global batch; the batch must split evenly over the ranks."""
        if batch < 1:
            raise InputError(f"{what} must be positive, got {batch}")
        if batch % self.world:
            raise InputError(
                f"{what} {batch} is the batch of all {self.world} processes together: "
                f"it must be a multiple of {self.world}"
            )
        return batch // self.world

    def share(self, rows: np.ndarray) -> tuple[np.ndarray, float]:
        """This rank's contiguous part of a global batch's `rows` and the weight of its mean loss.

        The weight (local rows x ranks / global rows) makes DDP's mean of the ranks' gradients
        the gradient of the whole batch's mean. A rank left without rows (a last batch smaller
        than the world) gets one row at weight 0, so that it still joins the gradient reduction.
        """
        if not self.distributed:
            return rows, 1.0
        mine = np.array_split(rows, self.world)[self.rank]
        if len(mine) == 0:
            return rows[:1], 0.0
        return mine, len(mine) * self.world / len(rows)

    def all_finite(self, loss: torch.Tensor) -> bool:
        """Whether the loss is finite on every rank: all stop together or none does."""
        ok = torch.isfinite(loss.detach()).to(torch.float32).reshape(1)
        if self.distributed:
            dist.all_reduce(ok, op=dist.ReduceOp.MIN)
        return bool(ok.item() > 0)

    def finite_weights(self, model: nn.Module) -> bool:
        """Whether every parameter and buffer of `model` is finite on every rank: checked before a
        checkpoint is written, since a finite loss can still be followed by a step (an absurd lr)
        that turns the weights to inf or NaN."""
        tensors = [*model.parameters(), *model.buffers()]
        ok = all(bool(torch.isfinite(t).all()) for t in tensors if t.is_floating_point())
        return self.all_finite(torch.tensor(1.0 if ok else math.nan, device=self.device))

    def sum(self, values: list[float]) -> list[float]:
        """Element-wise sums over the ranks (the epoch's loss sums and counts)."""
        if not self.distributed:
            return values
        t = torch.tensor(values, dtype=torch.float64, device=self.device)
        dist.all_reduce(t)
        return [float(v) for v in t.tolist()]

    def wrap(self, model: nn.Module) -> nn.Module:
        """`model` in DDP when there are several ranks (batch norm synchronised on GPUs, where
        torch supports it; on CPUs each rank normalises over its own share)."""
        if not self.distributed:
            return model
        if self.device.type == "cuda":
            model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
            return nn.parallel.DistributedDataParallel(model, device_ids=[self.local_rank])
        return nn.parallel.DistributedDataParallel(model)


def _from_env(use_cuda: bool) -> tuple[int, int, int, torch.device]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0")) if world > 1 else 0
    local_rank = int(os.environ.get("LOCAL_RANK", "0")) if world > 1 else 0
    if use_cuda and torch.cuda.is_available():
        torch.cuda.set_device(local_rank)
        return rank, world, local_rank, torch.device("cuda", local_rank)
    return rank, world, local_rank, torch.device("cpu")


@contextmanager
def process_group(use_cuda: bool = True) -> Iterator[Ranks]:
    """This process's `Ranks` from torchrun's environment, in a process group while inside.

    A group that is already there (a caller's) is used and left alone; one made here is
    destroyed on the way out, also on errors.
    """
    rank, world, local_rank, device = _from_env(use_cuda)
    made = False
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
        made = True
    try:
        yield Ranks(rank=rank, world=world, local_rank=local_rank, device=device)
    finally:
        if made and dist.is_initialized():
            dist.destroy_process_group()


def is_main_process() -> bool:
    """Whether this process is rank 0 (or runs alone): the one that reports and writes."""
    return int(os.environ.get("WORLD_SIZE", "1")) <= 1 or os.environ.get("RANK", "0") == "0"


def torchrun_argv(nproc: int, argv: Sequence[str], option: str = "--nproc") -> list[str]:
    """The command that runs ``depthkit ARGV`` (without `option` and its value) in `nproc`
    processes on this machine: ``python -m torch.distributed.run --standalone ... -m depthkit``."""
    rest: list[str] = []
    skip = False
    for arg in argv:
        if skip:
            skip = False
        elif arg == option:
            skip = True
        elif not arg.startswith(option + "="):
            rest.append(arg)
    return [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        f"--nproc-per-node={nproc}",
        "-m",
        "depthkit",
        *rest,
    ]


def relaunch(nproc: int, argv: Sequence[str], option: str = "--nproc") -> int:
    """Run this command again in `nproc` processes under torchrun; returns its exit code."""
    if nproc < 1:
        raise InputError(f"{option} must be at least 1, got {nproc}")
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise InputError(f"{option} {nproc} under torchrun: torchrun already started the processes")
    return subprocess.run(torchrun_argv(nproc, argv, option), check=False).returncode
