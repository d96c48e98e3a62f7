"""Learned models (the seVAE and its vanilla twin, the CPN, the FFT baseline) and running them:
loading (`load`), model input (`input`), stored latents (`latents`), export (`export`)."""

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
