"""Batches from the store loaders, on the device and at the model's input size.

Downsampling by an integer factor (270x480 -> 135x240) pools each block: depth is the
nearest valid depth in the block (a thin obstacle one pixel wide survives), a block is valid
if any of its pixels is, and a pixel weight is the block's largest (thin pixels keep their
nu, computed at store resolution). Other size changes use nearest-neighbour sampling.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from depthkit.data.normalize import INVALID_VALUE

__all__ = ["Batch", "prepare_batch", "resize_batch"]

Batch = dict[str, torch.Tensor]


def resize_batch(
    depth: torch.Tensor, valid: torch.Tensor, weight: torch.Tensor, size: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B,1,H,W) depth, valid, weight at `size`; see the module docstring for the rule."""
    h, w = depth.shape[-2:]
    if (h, w) == tuple(size):
        return depth, valid, weight
    th, tw = size
    if h % th == 0 and w % tw == 0:
        k = (h // th, w // tw)
        far = torch.where(valid, depth, torch.full_like(depth, float("inf")))
        near = -F.max_pool2d(-far, kernel_size=k, stride=k)
        v = F.max_pool2d(valid.to(depth.dtype), kernel_size=k, stride=k) > 0
        d = torch.where(v, near, torch.full_like(near, INVALID_VALUE))
        wt = F.max_pool2d(weight, kernel_size=k, stride=k)
        return d, v, wt
    d = F.interpolate(depth, size=size, mode="nearest")
    v = F.interpolate(valid.to(depth.dtype), size=size, mode="nearest") > 0
    wt = F.interpolate(weight, size=size, mode="nearest")
    return d, v, wt


def prepare_batch(
    batch: Batch, size: tuple[int, int], device: torch.device
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """depth, valid, weight of a loader batch on `device`, resized to `size`."""
    depth = batch["depth"].to(device, non_blocking=True)
    valid = batch["valid"].to(device, non_blocking=True)
    weight = batch["weight"].to(device, non_blocking=True)
    return resize_batch(depth, valid, weight, size)
