from __future__ import annotations

import torch

from depthkit.models import fft_baseline, fft_compress
from depthkit.models.fft import mirror_index


def test_keeps_64_independent_coefficients_the_128_reals_of_a_latent() -> None:
    torch.manual_seed(0)
    depth = torch.rand(2, 27, 48)
    spec = fft_compress(depth, keep=64)
    full = torch.fft.fft2(depth.double())
    mirror = mirror_index(27, 48)
    for b in range(2):
        kept = spec[b].flatten() != 0
        assert torch.equal(kept, kept[mirror])  # the kept set is its own mirror image
        own = torch.arange(27 * 48)
        independent = kept & (own <= mirror)
        assert int(independent.sum()) == 64
        self_mirrored = int((independent & (own == mirror)).sum())
        reals = 2 * 64 - self_mirrored  # a self-mirrored coefficient is real
        assert reals >= 124 and int(kept.sum()) == reals
        mag = full[b].flatten().abs()
        assert mag[kept].min() >= mag[~kept].max()
        assert torch.equal(spec[b].flatten()[kept], full[b].flatten()[kept])


def test_reconstruction_is_the_inverse_of_the_kept_spectrum() -> None:
    torch.manual_seed(1)
    depth = torch.rand(1, 16, 20)
    rec = fft_baseline(depth, keep=64)
    assert rec.dtype == depth.dtype and rec.shape == depth.shape
    inverse = torch.fft.ifft2(fft_compress(depth, 64))
    assert inverse.imag.abs().max() < 1e-9  # a symmetric spectrum: nothing is lost to the real part
    assert torch.allclose(rec.double(), inverse.real, atol=1e-6)
    assert torch.allclose(fft_baseline(depth, keep=16 * 20), depth, atol=1e-5)
    err_few = (fft_baseline(depth, keep=8) - depth).pow(2).mean()
    err_many = (fft_baseline(depth, keep=128) - depth).pow(2).mean()
    assert err_many < err_few
