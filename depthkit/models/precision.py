"""Numeric precision for training and inference: fp32, or bf16 autocast where it pays.

bf16 autocast runs convolutions and matrix products in bfloat16 while the parameters, the
loss and the optimiser state stay fp32 (so checkpoints stay fp32). It is fast only where
the hardware multiplies bf16 natively: CPUs with AMX or AVX512-BF16, CUDA GPUs with bf16
support; elsewhere it is emulated and slower than fp32, so ``auto`` picks bf16 only there.
Convolutional models also run in the channels-last memory layout, which oneDNN prefers on
the CPU in either precision.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from functools import lru_cache
from pathlib import Path

import torch
from torch import nn

from depthkit.errors import InputError

__all__ = [
    "PRECISIONS",
    "autocast",
    "bf16_supported",
    "channels_last",
    "resolve_precision",
    "to_layout",
]

PRECISIONS = ("auto", "fp32", "bf16")


@lru_cache(maxsize=1)
def _cpu_flags() -> frozenset[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


def bf16_supported(device: torch.device | str = "cpu") -> bool:
    """Whether `device` multiplies bf16 natively (AMX / AVX512-BF16 CPUs, bf16 CUDA GPUs)."""
    dev = torch.device(device)
    if dev.type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    if dev.type != "cpu":
        return False
    probes = [getattr(torch.cpu, n, None) for n in ("_is_amx_tile_supported", "_is_avx512_bf16_supported")]
    if any(p is not None and p() for p in probes):
        return True
    return bool(_cpu_flags() & {"amx_bf16", "avx512_bf16"})


def resolve_precision(precision: str, device: torch.device | str = "cpu") -> str:
    """``auto`` | ``fp32`` | ``bf16`` -> the precision to run at on `device` (``fp32`` or ``bf16``)."""
    if precision not in PRECISIONS:
        raise InputError(f"--precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "auto":
        return "bf16" if bf16_supported(device) else "fp32"
    if precision == "bf16" and torch.device(device).type not in ("cpu", "cuda"):
        raise InputError(f"--precision bf16 is not available on {device}")
    return precision


@contextlib.contextmanager
def autocast(precision: str, device: torch.device | str = "cpu") -> Iterator[None]:
    """bf16 autocast for the forward pass when `precision` (resolved) is ``bf16``; nothing otherwise."""
    dev = torch.device(device)
    with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=precision == "bf16"):
        yield


def channels_last(model: nn.Module) -> nn.Module:
    """`model` with its 4-D parameters in the channels-last layout (in place; values unchanged)."""
    return model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]


def to_layout(x: torch.Tensor) -> torch.Tensor:
    """A (B, C, H, W) batch in the channels-last layout; other tensors as they are."""
    return x.contiguous(memory_format=torch.channels_last) if x.dim() == 4 else x
