"""The semantically-enhanced VAE (seVAE) of the paper, and its loss.

Architecture as the authors published it for 1x270x480 input and a latent of J = 128:

Encoder (DroNet/ResNet-8 variant, no batch norm, no max-pool)::

    conv 5x5/2 pad 2 (32) -> conv 3x3/2 pad 2 (32) -> ELU = a
    block 1: conv 5x5/2 pad 1 (32) -> conv 3x3/1 pad 1 (64); skip conv 4x4/2 pad 1 (64) of a; add, ELU = b
    block 2: conv 5x5/2 pad 2 (64) -> conv 3x3/2 pad 1 (128); skip conv 5x5/4 pad (2,1) (128) of b; add, ELU
    conv 5x5/2 (128) -> 128x3x6 = 2304 -> dense 512 + ELU -> dense 2J = (mu, log sigma^2)

The first convolution has padding 2 as in the authors' code; without it the two branches of
block 1 disagree by one row and column at 270x480.

Decoder::

    dense 512 + ReLU -> dense 128*9*15 -> 128x9x15
    tconv 3x3/1 pad 1 (128), 5x5/2 pad 2 out-pad (0,1) (64), 6x6/4 pad 2 (32),
    6x6/2 out-pad (0,1) (16), 4x4/2 pad 2 (1) -> 1x270x480, ReLU between, logits out

Everything that depends on the input size (the skip convolutions' padding, the flatten size,
the decoder's start grid and output paddings) comes from `geometry_for`, which reproduces the
numbers above at 270x480 and derives working ones for other sizes such as 135x240.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from depthkit.errors import InputError

__all__ = [
    "LATENT_DIM",
    "PAPER_SIZE",
    "SeVAE",
    "SeVAEEncoder",
    "SeVAEGeometry",
    "SeVAELoss",
    "SeVAEModelConfig",
    "geometry_for",
    "kl_divergence",
    "parse_size",
    "sevae_loss",
]

LATENT_DIM = 128
PAPER_SIZE = (270, 480)

Pair = tuple[int, int]

# (in, out, kernel, stride, padding) of the encoder's main path; the skip convolutions'
# padding is derived, the paper's value preferred.
_STEM0 = (1, 32, 5, 2, 2)
_STEM1 = (32, 32, 3, 2, 2)
_B1_0 = (32, 32, 5, 2, 1)
_B1_1 = (32, 64, 3, 1, 1)
_B1_SKIP = (32, 64, 4, 2, (1, 1))
_B2_0 = (64, 64, 5, 2, 2)
_B2_1 = (64, 128, 3, 2, 1)
_B2_SKIP = (64, 128, 5, 4, (2, 1))
_HEAD = (128, 128, 5, 2, 0)
# (in, out, kernel, stride, padding) of the decoder's transposed convolutions
_DECODER = ((128, 128, 3, 1, 1), (128, 64, 5, 2, 2), (64, 32, 6, 4, 2), (32, 16, 6, 2, 0), (16, 1, 4, 2, 2))
_DENSE_ENC = 512
_DENSE_DEC = 512


def _conv_out(n: int, k: int, s: int, p: int) -> int:
    return (n + 2 * p - k) // s + 1


def _tconv_out(n: int, k: int, s: int, p: int, op: int) -> int:
    return (n - 1) * s - 2 * p + k + op


@dataclass(frozen=True)
class SeVAEGeometry:
    """Input-size-dependent layer arithmetic of the seVAE."""

    height: int
    width: int
    skip1_padding: Pair
    skip2_padding: Pair
    code_grid: Pair  # spatial size after the encoder's last convolution
    decoder_grid: Pair  # spatial size the decoder's dense layer is reshaped to
    output_padding: tuple[Pair, ...]  # one per transposed convolution

    @property
    def flat(self) -> int:
        return _HEAD[1] * self.code_grid[0] * self.code_grid[1]

    @property
    def decoder_flat(self) -> int:
        return _DECODER[0][0] * self.decoder_grid[0] * self.decoder_grid[1]


def _skip_padding(n_in: int, target: int, k: int, s: int, preferred: int) -> int | None:
    candidates = sorted(range(k), key=lambda p: (p != preferred, abs(p - preferred), p))
    for p in candidates:
        if _conv_out(n_in, k, s, p) == target:
            return p
    return None


def _decoder_axis(target: int) -> tuple[int, tuple[int, ...]] | None:
    """Smallest start size and output paddings (zeros first) that make the decoder end at `target`."""

    def search(n: int, layer: int) -> tuple[int, ...] | None:
        if layer == len(_DECODER):
            return () if n == target else None
        _, _, k, s, p = _DECODER[layer]
        for op in range(s):
            out = _tconv_out(n, k, s, p, op)
            if out < 1 or out > target:
                continue
            rest = search(out, layer + 1)
            if rest is not None:
                return (op, *rest)
        return None

    for start in range(1, target + 1):
        ops = search(start, 0)
        if ops is not None:
            return start, ops
    return None


def geometry_for(height: int, width: int) -> SeVAEGeometry:
    """Layer arithmetic for a 1 x `height` x `width` input; `InputError` if no padding fits."""
    if height < 1 or width < 1:
        raise InputError(f"seVAE input size must be positive, got {height}x{width}")
    skip1: list[int] = []
    skip2: list[int] = []
    code: list[int] = []
    for axis, n in enumerate((height, width)):
        a = _conv_out(_conv_out(n, *_STEM0[2:]), *_STEM1[2:])
        b = _conv_out(_conv_out(a, *_B1_0[2:]), *_B1_1[2:])
        p1 = _skip_padding(a, b, _B1_SKIP[2], _B1_SKIP[3], _B1_SKIP[4][axis])
        c = _conv_out(_conv_out(b, *_B2_0[2:]), *_B2_1[2:])
        p2 = _skip_padding(b, c, _B2_SKIP[2], _B2_SKIP[3], _B2_SKIP[4][axis])
        d = _conv_out(c, *_HEAD[2:])
        if p1 is None or p2 is None or min(a, b, c, d) < 1:
            raise InputError(
                f"seVAE: input size {height}x{width} is not supported (the encoder's branches do not align)"
            )
        skip1.append(p1)
        skip2.append(p2)
        code.append(d)
    dec_h = _decoder_axis(height)
    dec_w = _decoder_axis(width)
    if dec_h is None or dec_w is None:
        raise InputError(f"seVAE: no decoder output padding reaches {height}x{width}")
    return SeVAEGeometry(
        height=height,
        width=width,
        skip1_padding=(skip1[0], skip1[1]),
        skip2_padding=(skip2[0], skip2[1]),
        code_grid=(code[0], code[1]),
        decoder_grid=(dec_h[0], dec_w[0]),
        output_padding=tuple((oh, ow) for oh, ow in zip(dec_h[1], dec_w[1], strict=True)),
    )


def parse_size(text: str) -> tuple[int, int]:
    """``"135x240"`` -> (135, 240)."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if m is None:
        raise InputError(f"size must look like HEIGHTxWIDTH (e.g. 270x480), got {text!r}")
    return int(m.group(1)), int(m.group(2))


@dataclass(frozen=True)
class SeVAEModelConfig:
    """What builds a seVAE and says how it was trained, kept in its checkpoint as ``model_config``.

    The vanilla VAE has the seVAE's architecture and differs only in its loss."""

    size: str  # "HxW", the input size
    vanilla: bool = False
    latent_dim: int = LATENT_DIM

    @property
    def hw(self) -> tuple[int, int]:
        return parse_size(self.size)

    @property
    def kind(self) -> str:
        return "vanilla-vae" if self.vanilla else "sevae"

    def to_dict(self) -> dict[str, str | bool | int]:
        return {"size": self.size, "vanilla": self.vanilla, "latent_dim": self.latent_dim}


def _conv(spec: tuple[int, int, int, int, int | Pair]) -> nn.Conv2d:
    cin, cout, k, s, p = spec
    return nn.Conv2d(cin, cout, kernel_size=k, stride=s, padding=p)


class SeVAEEncoder(nn.Module):
    """Depth (B,1,H,W) -> (mu, logvar), each (B, latent_dim)."""

    def __init__(self, geometry: SeVAEGeometry, latent_dim: int = LATENT_DIM) -> None:
        super().__init__()
        g = geometry
        self.latent_dim = latent_dim
        self.stem0 = _conv(_STEM0)
        self.stem1 = _conv(_STEM1)
        self.b1_0 = _conv(_B1_0)
        self.b1_1 = _conv(_B1_1)
        self.b1_skip = _conv((*_B1_SKIP[:4], g.skip1_padding))
        self.b2_0 = _conv(_B2_0)
        self.b2_1 = _conv(_B2_1)
        self.b2_skip = _conv((*_B2_SKIP[:4], g.skip2_padding))
        self.head = _conv(_HEAD)
        self.dense0 = nn.Linear(g.flat, _DENSE_ENC)
        self.dense1 = nn.Linear(_DENSE_ENC, 2 * latent_dim)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """The last convolution's output (B, 128, *code_grid)."""
        a = F.elu(self.stem1(self.stem0(x)))
        b = F.elu(self.b1_1(self.b1_0(a)) + self.b1_skip(a))
        c = F.elu(self.b2_1(self.b2_0(b)) + self.b2_skip(b))
        return self.head(c)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = F.elu(self.dense0(self.features(x).flatten(1)))
        stats = self.dense1(h)
        return stats[:, : self.latent_dim], stats[:, self.latent_dim :]


class SeVAEDecoder(nn.Module):
    """Latent (B, latent_dim) -> logits (B,1,H,W)."""

    def __init__(self, geometry: SeVAEGeometry, latent_dim: int = LATENT_DIM) -> None:
        super().__init__()
        self.grid = geometry.decoder_grid
        self.dense0 = nn.Linear(latent_dim, _DENSE_DEC)
        self.dense1 = nn.Linear(_DENSE_DEC, geometry.decoder_flat)
        self.deconvs = nn.ModuleList(
            nn.ConvTranspose2d(cin, cout, kernel_size=k, stride=s, padding=p, output_padding=op)
            for (cin, cout, k, s, p), op in zip(_DECODER, geometry.output_padding, strict=True)
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = self.dense1(F.relu(self.dense0(z)))
        x = h.view(h.shape[0], _DECODER[0][0], *self.grid)
        for i, deconv in enumerate(self.deconvs):
            x = deconv(x)
            if i < len(self.deconvs) - 1:
                x = F.relu(x)
        return x


class SeVAE(nn.Module):
    """Encoder + decoder. ``forward`` returns (logits, mu, logvar); the reconstruction is
    ``sigmoid(logits)``. In training mode z is sampled (reparameterisation), in eval mode z = mu."""

    def __init__(self, height: int = PAPER_SIZE[0], width: int = PAPER_SIZE[1], latent_dim: int = LATENT_DIM) -> None:
        super().__init__()
        self.geometry = geometry_for(height, width)
        self.latent_dim = latent_dim
        self.encoder = SeVAEEncoder(self.geometry, latent_dim)
        self.decoder = SeVAEDecoder(self.geometry, latent_dim)

    @property
    def size(self) -> tuple[int, int]:
        return self.geometry.height, self.geometry.width

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """The latent mean mu (B, latent_dim): what the CPN consumes."""
        return self.encoder(x)[0]

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        return self.decoder(z)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        mu, logvar = self.encoder(x)
        z = mu + torch.exp(0.5 * logvar) * torch.randn_like(mu) if self.training else mu
        return self.decoder(z), mu, logvar

    @torch.no_grad()
    def reconstruct(self, x: torch.Tensor) -> torch.Tensor:
        """sigmoid(decode(mu)) in [0, 1], without sampling."""
        return torch.sigmoid(self.decoder(self.encode(x)))


class SeVAELoss(NamedTuple):
    """Batch means: ``total`` (what is minimised), ``recon`` and ``kl`` (unscaled)."""

    total: torch.Tensor
    recon: torch.Tensor
    kl: torch.Tensor


def kl_divergence(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, sigma^2) || N(0, I)) per sample, summed over the latent: (B,)."""
    return -0.5 * torch.sum(1.0 + logvar - mu.pow(2) - logvar.exp(), dim=1)


def sevae_loss(
    logits: torch.Tensor,
    x: torch.Tensor,
    valid: torch.Tensor,
    weight: torch.Tensor | None,
    mu: torch.Tensor,
    logvar: torch.Tensor,
    beta: float = 1.0,
) -> SeVAELoss:
    """L = sum over pixels of (x - sigmoid(logits))^2 * valid * nu + beta * J / (H W) * KL.

    Both terms are per image; the returned values are means over the batch. ``weight=None``
    (nu = 1 everywhere) is the vanilla VAE; invalid pixels never count in either.
    """
    h, w = x.shape[-2:]
    err = (x - torch.sigmoid(logits)).pow(2) * valid.to(x.dtype)
    if weight is not None:
        err = err * weight
    recon = err.flatten(1).sum(dim=1)
    kl = kl_divergence(mu, logvar)
    beta_norm = beta * mu.shape[1] / (h * w)
    total = (recon + beta_norm * kl).mean()
    return SeVAELoss(total=total, recon=recon.mean(), kl=kl.mean())
