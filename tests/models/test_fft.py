from __future__ import annotations

import torch

from depthkit.models import fft_baseline, fft_compress


def test_keeps_exactly_64_largest_coefficients() -> None:
    torch.manual_seed(0)
    depth = torch.rand(2, 27, 48)
    spec = fft_compress(depth, keep=64)
    full = torch.fft.fft2(depth.double())
    for b in range(2):
        kept = spec[b] != 0
        assert int(kept.sum()) == 64
        smallest_kept = full[b].abs()[kept].min()
        largest_dropped = full[b].abs()[~kept].max()
        assert smallest_kept >= largest_dropped
        assert torch.equal(spec[b][kept], full[b][kept])


def test_reconstruction_is_the_inverse_of_the_kept_spectrum() -> None:
    torch.manual_seed(1)
    depth = torch.rand(1, 16, 20)
    rec = fft_baseline(depth, keep=64)
    assert rec.dtype == depth.dtype and rec.shape == depth.shape
    assert torch.allclose(rec.double(), torch.fft.ifft2(fft_compress(depth, 64)).real, atol=1e-6)
    assert torch.allclose(fft_baseline(depth, keep=16 * 20), depth, atol=1e-5)
    err_few = (fft_baseline(depth, keep=8) - depth).pow(2).mean()
    err_many = (fft_baseline(depth, keep=128) - depth).pow(2).mean()
    assert err_many < err_few
