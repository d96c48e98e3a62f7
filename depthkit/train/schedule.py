"""Learning-rate schedules shared by the trainers: constant, or cosine decay, each after an
optional linear warm-up.

The rate is a function of the optimiser step alone, so a resumed run continues the schedule
where it stopped; the total is the run's ``epochs`` times the steps per epoch.
"""

from __future__ import annotations

import math

import torch

from depthkit.errors import InputError

__all__ = ["SCHEDULES", "check_schedule", "lr_at", "set_lr"]

SCHEDULES = ("constant", "cosine")


def check_schedule(schedule: str, warmup: int) -> None:
    """`InputError` naming the option if `schedule` or `warmup` is not usable."""
    if schedule not in SCHEDULES:
        raise InputError(f"--lr-schedule must be one of {', '.join(SCHEDULES)}, got {schedule!r}")
    if warmup < 0:
        raise InputError(f"--warmup must be 0 or more optimiser steps, got {warmup}")


def lr_at(step: int, total: int, lr: float, schedule: str = "constant", warmup: int = 0) -> float:
    """The rate of optimiser step `step` (0-based) of `total`: a linear ramp over the first
    `warmup` steps, then `lr` (constant) or a half cosine from `lr` to 0 at `total`."""
    if warmup > 0 and step < warmup:
        return lr * (step + 1) / warmup
    if schedule == "constant":
        return lr
    span = max(total - warmup, 1)
    progress = min(max(step - warmup, 0) / span, 1.0)
    return lr * 0.5 * (1.0 + math.cos(math.pi * progress))


def set_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr
