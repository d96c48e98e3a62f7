"""The FFT compression baseline of the paper's Table I.

A depth image is replaced by the `keep` largest-magnitude complex coefficients of its 2-D
FFT (the others zeroed) and transformed back; 64 complex numbers match the 128 reals of the
VAEs' latent. The real part of the inverse is returned, not clipped to [0, 1].
"""

from __future__ import annotations

import torch

__all__ = ["fft_baseline", "fft_compress"]


def fft_compress(depth: torch.Tensor, keep: int = 64) -> torch.Tensor:
    """The 2-D spectrum of each image (last two dims) with all but `keep` coefficients zeroed."""
    if keep < 1:
        raise ValueError(f"keep must be positive, got {keep}")
    spec = torch.fft.fft2(depth.to(torch.float64))
    flat = spec.flatten(-2)
    keep = min(keep, flat.shape[-1])
    idx = flat.abs().topk(keep, dim=-1).indices
    mask = torch.zeros(flat.shape, dtype=torch.bool, device=flat.device)
    mask.scatter_(-1, idx, True)
    return torch.where(mask, flat, torch.zeros((), dtype=flat.dtype, device=flat.device)).view(spec.shape)


def fft_baseline(depth: torch.Tensor, keep: int = 64) -> torch.Tensor:
    """Reconstruction from the `keep` largest FFT coefficients, in the input's dtype."""
    return torch.fft.ifft2(fft_compress(depth, keep)).real.to(depth.dtype)
