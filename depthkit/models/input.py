"""How depth becomes model input: one rule for training, encoding, evaluation and flight.

Store depth (integer units, or metres with ``depth_unit_m=1``) is divided by the store's
``max_depth_m`` into [0, 1] and invalid pixels get `INVALID_VALUE` (`depthkit.data.normalize`,
also what the training loader's workers run). The frame is then brought to the model's input
size by the rule of `depthkit.geometry.fit_frame` (``fit="stretch"``, ``resample="mindepth"``):
the output pixels' footprints partition the source, an output pixel takes the nearest valid
depth of its footprint, is valid if any pixel of it is, and takes the largest weight of its
*valid* pixels (thin pixels keep their nu, computed at store resolution; 1 where none is
valid). A one-pixel-wide rod therefore survives any shrink factor, integer or not, and a rod
pixel the sensor dropped never makes a thin-weighted pixel whose depth is the background's.
An axis that grows takes each footprint's centre pixel.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

from depthkit.data.normalize import INVALID_VALUE, normalize_depth
from depthkit.geometry import _bounds, _centres

__all__ = ["Batch", "batch_to_input", "depth_to_input", "resize_input"]

Batch = dict[str, torch.Tensor]


def _along(x: torch.Tensor, axis: int, n_out: int, reduce: Literal["min", "max"]) -> torch.Tensor:
    """`x` with `axis` resampled to `n_out` by `fit_frame`'s footprints, reduced by `reduce`."""
    n = x.shape[axis]
    if n_out == n:
        return x
    if n_out > n:
        return x.index_select(axis, torch.from_numpy(_centres(n, n_out)).to(x.device))
    starts = _bounds(n, n_out)
    ends = np.append(starts[1:], n)
    k = int((ends - starts).max())
    # every footprint padded to k pixels by repeating its last one (no effect on min or max)
    index = np.minimum(starts[:, None] + np.arange(k), ends[:, None] - 1).ravel()
    picked = x.index_select(axis, torch.from_numpy(index).to(x.device))
    shape = list(x.shape)
    shape[axis : axis + 1] = [n_out, k]
    picked = picked.reshape(shape)
    return picked.amin(dim=axis + 1) if reduce == "min" else picked.amax(dim=axis + 1)


def _footprint(x: torch.Tensor, size: tuple[int, int], reduce: Literal["min", "max"]) -> torch.Tensor:
    return _along(_along(x, -2 % x.ndim, size[0], reduce), -1 % x.ndim, size[1], reduce)


def resize_input(
    depth: torch.Tensor, valid: torch.Tensor, weight: torch.Tensor, size: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(B,1,H,W) normalised depth, valid, weight at `size`, by the rule of the module docstring."""
    h, w = depth.shape[-2:]
    size = (int(size[0]), int(size[1]))
    if (h, w) == size:
        return depth, valid, weight
    th, tw = size
    far = torch.where(valid, depth, torch.full_like(depth, float("inf")))
    seen = torch.where(valid, weight, torch.zeros_like(weight))  # weights of valid pixels only
    if h % th == 0 and w % tw == 0:  # equal footprints: pooling computes the same, faster
        k = (h // th, w // tw)
        near = -F.max_pool2d(-far, kernel_size=k, stride=k)
        v = F.max_pool2d(valid.to(depth.dtype), kernel_size=k, stride=k) > 0
        wt = F.max_pool2d(seen, kernel_size=k, stride=k)
    else:
        near = _footprint(far, size, "min")
        v = _footprint(valid.to(torch.uint8), size, "max") > 0
        wt = _footprint(seen, size, "max")
    d = torch.where(v, near, torch.full_like(near, INVALID_VALUE))
    return d, v, torch.where(v, wt, torch.ones_like(wt))


def depth_to_input(
    depth: np.ndarray,
    valid: np.ndarray | None = None,
    *,
    depth_unit_m: float,
    max_depth_m: float,
    size: tuple[int, int] | None = None,
    flip: bool = False,
) -> torch.Tensor:
    """Store depth (N,H,W) or (H,W) -> model input (N,1,h,w) float32 at `size` (default: as is).

    A pixel is valid where depth > 0 (and finite, for float depth) and `valid`, if given, holds:
    the store's rule, which the training loader applies too. `flip` mirrors left-right."""
    depth = np.asarray(depth)
    if depth.ndim == 2:
        depth = depth[None]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(depth) & (depth > 0) if np.issubdtype(depth.dtype, np.floating) else depth > 0
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool).reshape(depth.shape)
    valid = ok
    if flip:
        depth, valid = depth[..., ::-1], valid[..., ::-1]
    depth, valid = np.ascontiguousarray(depth), np.ascontiguousarray(valid)
    x = torch.from_numpy(normalize_depth(depth, valid, depth_unit_m, max_depth_m))[:, None]
    if size is None:
        return x
    v = torch.from_numpy(valid)[:, None]
    return resize_input(x, v, torch.ones_like(x), size)[0]


def batch_to_input(
    batch: Batch, size: tuple[int, int], device: torch.device
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """depth, valid, weight of a store loader's batch (normalised already) on `device`, at `size`."""
    depth = batch["depth"].to(device, non_blocking=True)
    valid = batch["valid"].to(device, non_blocking=True)
    weight = batch["weight"].to(device, non_blocking=True)
    return resize_input(depth, valid, weight, size)
