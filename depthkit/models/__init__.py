"""Learned models: the seVAE (and its vanilla twin) and the FFT compression baseline."""

from depthkit.models.fft import fft_baseline, fft_compress
from depthkit.models.sevae import (
    LATENT_DIM,
    PAPER_SIZE,
    SeVAE,
    SeVAEGeometry,
    SeVAELoss,
    geometry_for,
    kl_divergence,
    parse_size,
    sevae_loss,
)

__all__ = [
    "LATENT_DIM",
    "PAPER_SIZE",
    "SeVAE",
    "SeVAEGeometry",
    "SeVAELoss",
    "fft_baseline",
    "fft_compress",
    "geometry_for",
    "kl_divergence",
    "parse_size",
    "sevae_loss",
]
