"""The FFT compression baseline of the paper's Table I.

A depth image is replaced by the `keep` largest-magnitude independent complex coefficients
of its 2-D FFT (the others zeroed) and transformed back. A real image's spectrum is
conjugate-symmetric (X[-k] = conj X[k]), so a coefficient and its mirror are one number:
each kept coefficient keeps its mirror too, and 64 independent complex numbers are the 128
reals of the VAEs' latent (the few self-mirrored ones, such as the mean, are real and carry
one real each). The real part of the inverse is returned, not clipped to [0, 1].
"""

from __future__ import annotations

import torch

__all__ = ["fft_baseline", "fft_compress", "mirror_index"]


def mirror_index(height: int, width: int, device: torch.device | None = None) -> torch.Tensor:
    """For each flat index k of an (height, width) spectrum, the flat index of -k."""
    r = torch.arange(height, device=device)[:, None]
    c = torch.arange(width, device=device)[None, :]
    return (((-r) % height) * width + (-c) % width).flatten()


def fft_compress(depth: torch.Tensor, keep: int = 64) -> torch.Tensor:
    """The 2-D spectrum of each image (last two dims) with all but `keep` independent coefficients zeroed."""
    if keep < 1:
        raise ValueError(f"keep must be positive, got {keep}")
    spec = torch.fft.fft2(depth.to(torch.float64))
    h, w = spec.shape[-2:]
    flat = spec.flatten(-2)
    mirror = mirror_index(h, w, flat.device)
    own = torch.arange(h * w, device=flat.device)
    canonical = own <= mirror  # one representative per conjugate pair
    keep = min(keep, int(canonical.sum()))
    mag = torch.where(canonical, flat.abs(), torch.full((), -1.0, dtype=torch.float64, device=flat.device))
    idx = mag.topk(keep, dim=-1).indices
    mask = torch.zeros(flat.shape, dtype=torch.bool, device=flat.device)
    mask.scatter_(-1, idx, True)
    mask.scatter_(-1, mirror[idx], True)
    return torch.where(mask, flat, torch.zeros((), dtype=flat.dtype, device=flat.device)).view(spec.shape)


def fft_baseline(depth: torch.Tensor, keep: int = 64) -> torch.Tensor:
    """Reconstruction from the `keep` largest independent FFT coefficients, in the input's dtype."""
    return torch.fft.ifft2(fft_compress(depth, keep)).real.to(depth.dtype)
