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

Everything that depends on the input size (strides, the skip convolutions' padding, the
decoder's output paddings) comes from `geometry_for`, which reproduces the numbers above at
270x480 and keeps the paper's grids (2304 features into the dense layer, a 9x15 decoder
start, 11.6 M parameters) at smaller sizes such as 135x240 by dropping strides.
"""

from __future__ import annotations

import functools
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


# The grids the published network has at 270x480: every size keeps them (see `geometry_for`).
PAPER_CODE_GRID = (3, 6)
PAPER_DECODER_GRID = (9, 15)
# "paper": the grids above at every size, strides dropped where the input is smaller;
# "strided": every stride as published, the grids shrinking with the input (checkpoints
# written before the grids were kept; read back as they were trained)
GRIDS = ("paper", "strided")
_MAIN = (_STEM0, _STEM1, _B1_0, _B1_1, _B2_0, _B2_1, _HEAD)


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
    encoder_strides: tuple[Pair, ...] = tuple((s[3], s[3]) for s in _MAIN)  # one per main-path convolution
    decoder_strides: tuple[Pair, ...] = tuple((s[3], s[3]) for s in _DECODER)
    decoder_padding: tuple[Pair, ...] = tuple((s[4], s[4]) for s in _DECODER)
    grids: str = "paper"

    @property
    def flat(self) -> int:
        return _HEAD[1] * self.code_grid[0] * self.code_grid[1]

    @property
    def decoder_flat(self) -> int:
        return _DECODER[0][0] * self.decoder_grid[0] * self.decoder_grid[1]

    @property
    def skip_strides(self) -> tuple[Pair, Pair]:
        """Each skip convolution strides as far as its block's main path."""
        s = self.encoder_strides
        return (s[2][0] * s[3][0], s[2][1] * s[3][1]), (s[4][0] * s[5][0], s[4][1] * s[5][1])


def _skip_padding(n_in: int, target: int, k: int, s: int, preferred: int) -> int | None:
    candidates = sorted(range(k), key=lambda p: (p != preferred, abs(p - preferred), p))
    for p in candidates:
        if _conv_out(n_in, k, s, p) == target:
            return p
    return None


def _drops(strides: tuple[int, ...], *, last_first: bool) -> list[tuple[int, ...]]:
    """Every way to set some strides to 1: fewest dropped first, then those at the end of the
    list first (`last_first`) or those at its start."""
    strided = [i for i, s in enumerate(strides) if s > 1]
    subsets = [tuple(i for j, i in enumerate(strided) if mask >> j & 1) for mask in range(1 << len(strided))]
    subsets.sort(key=lambda sub: (len(sub), sorted(-i if last_first else i for i in sub)))
    return [tuple(1 if i in sub else s for i, s in enumerate(strides)) for sub in subsets]


def _encoder_axis(n: int, axis: int, strides: tuple[int, ...]) -> tuple[int, int, int] | None:
    """(skip 1 padding, skip 2 padding, code size) along one axis, or None if the branches do not align."""
    sizes = []
    for spec, s in zip(_MAIN, strides, strict=True):
        n = _conv_out(n, spec[2], s, spec[4])
        if n < 1:
            return None
        sizes.append(n)
    a, b, c, code = sizes[1], sizes[3], sizes[5], sizes[6]
    p1 = _skip_padding(a, b, _B1_SKIP[2], strides[2] * strides[3], _B1_SKIP[4][axis])
    p2 = _skip_padding(b, c, _B2_SKIP[2], strides[4] * strides[5], _B2_SKIP[4][axis])
    return None if p1 is None or p2 is None else (p1, p2, code)


def _decoder_axis(
    start: int, target: int, strides: tuple[int, ...], slack: int = 0
) -> tuple[tuple[int, ...], tuple[int, ...]] | None:
    """(paddings, output paddings) that take the decoder from `start` to `target`, each padding
    within `slack` of the paper's (nearest first) and output paddings zeros first, or None."""

    def search(n: int, layer: int) -> tuple[tuple[int, ...], tuple[int, ...]] | None:
        if layer == len(_DECODER):
            return ((), ()) if n == target else None
        _, _, k, _, paper = _DECODER[layer]
        s = strides[layer]
        for p in sorted(range(k), key=lambda q: (abs(q - paper), q)):
            if abs(p - paper) > slack:
                break
            for op in range(s):
                out = _tconv_out(n, k, s, p, op)
                if out < 1 or out > target + k:
                    continue
                rest = search(out, layer + 1)
                if rest is not None:
                    return (p, *rest[0]), (op, *rest[1])
        return None

    return search(start, 0)


def _nearest_paddings(
    start: int, target: int, strides: tuple[int, ...]
) -> tuple[tuple[int, ...], tuple[int, ...]] | None:
    """`_decoder_axis` with the paddings nearest the paper's that reach `target`."""
    return next((f for slack in range(3) if (f := _decoder_axis(start, target, strides, slack))), None)


# per axis: encoder strides, (skip paddings, code), decoder start, decoder strides, paddings, output paddings
_Axis = tuple[tuple[int, ...], tuple[int, int, int], int, tuple[int, ...], tuple[int, ...], tuple[int, ...]]


def _axis(n: int, axis: int, grids: str) -> _Axis:
    """The layer arithmetic of one axis (see `_Axis`); ValueError if none fits."""
    plain, plain_dec = tuple(c[3] for c in _MAIN), tuple(c[3] for c in _DECODER)
    if grids == "paper":
        # strides are dropped where the grid is smallest, so compute grows least: nearest the
        # code in the encoder; in the decoder as many, nearest its start (paddings re-derived)
        encoder = [(s, e) for s in _drops(plain, last_first=True) if (e := _encoder_axis(n, axis, s))]
        encoder = [(s, e) for s, e in encoder if e[2] == PAPER_CODE_GRID[axis]]
        if not encoder:
            raise ValueError
        start = PAPER_DECODER_GRID[axis]
        dropped = sum(a != b for a, b in zip(encoder[0][0], plain, strict=True))
        decoder = [
            (s, f)
            for s in _drops(plain_dec, last_first=False)
            if sum(a != b for a, b in zip(s, plain_dec, strict=True)) == dropped
            and (f := _nearest_paddings(start, n, s))
        ]
        decoder = decoder[:1]
    else:  # every stride as published; the decoder starts from the smallest grid that reaches n
        enc = _encoder_axis(n, axis, plain)
        encoder = [(plain, enc)] if enc else []
        first = next(((m, f) for m in range(1, n + 1) if (f := _decoder_axis(m, n, plain_dec)) is not None), None)
        start = first[0] if first else 0
        decoder = [(plain_dec, first[1])] if first else []
    if not encoder or not decoder:
        raise ValueError
    (strides, arithmetic), (dec_strides, (paddings, output)) = encoder[0], decoder[0]
    return strides, arithmetic, start, dec_strides, paddings, output


@functools.cache
def geometry_for(height: int, width: int, grids: str = "paper") -> SeVAEGeometry:
    """Layer arithmetic for a 1 x `height` x `width` input; `InputError` if no size rule fits.

    With ``grids="paper"`` (what training builds) the encoder's code grid is 3x6 and the
    decoder starts from 9x15 at every size, as the published network at 270x480: a smaller
    input drops the fewest strides that get there, where the grids are smallest (nearest the
    code in the encoder, nearest its start in the decoder, whose paddings are then derived
    anew). At 135x240 the second convolution of block 2 with its skip, and the decoder's
    first 5x5 transposed convolution, halve nothing, and the 6x6/4 one pads 3 rows instead of
    2. The dense layers, and so the parameter count, are the paper's at every size; a size
    larger than 270x480 or too small to reach the grids is refused."""
    if height < 1 or width < 1:
        raise InputError(f"seVAE input size must be positive, got {height}x{width}")
    if grids not in GRIDS:
        raise InputError(f"seVAE grids must be one of {', '.join(GRIDS)}, got {grids!r}")
    try:
        rows, cols = _axis(height, 0, grids), _axis(width, 1, grids)
    except ValueError:
        why = (
            "no strides dropped give the paper's 3x6 code grid and 9x15 decoder grid; 270x480 and 135x240 do"
            if grids == "paper"
            else "the encoder's branches do not align"
        )
        raise InputError(f"seVAE: input size {height}x{width} is not supported ({why})") from None
    return SeVAEGeometry(
        height=height,
        width=width,
        skip1_padding=(rows[1][0], cols[1][0]),
        skip2_padding=(rows[1][1], cols[1][1]),
        code_grid=(rows[1][2], cols[1][2]),
        decoder_grid=(rows[2], cols[2]),
        output_padding=tuple(zip(rows[5], cols[5], strict=True)),
        encoder_strides=tuple(zip(rows[0], cols[0], strict=True)),
        decoder_strides=tuple(zip(rows[3], cols[3], strict=True)),
        decoder_padding=tuple(zip(rows[4], cols[4], strict=True)),
        grids=grids,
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
    grids: str = "paper"  # see `geometry_for`; checkpoints without it are read by their weights

    @property
    def hw(self) -> tuple[int, int]:
        return parse_size(self.size)

    @property
    def kind(self) -> str:
        return "vanilla-vae" if self.vanilla else "sevae"

    def to_dict(self) -> dict[str, str | bool | int]:
        return {"size": self.size, "vanilla": self.vanilla, "latent_dim": self.latent_dim, "grids": self.grids}

    def build(self) -> SeVAE:
        """A fresh model of this config."""
        h, w = self.hw
        return SeVAE(h, w, latent_dim=self.latent_dim, grids=self.grids)


def _conv(spec: tuple[int, int, int, int, int | Pair], stride: Pair) -> nn.Conv2d:
    cin, cout, k, _, p = spec
    return nn.Conv2d(cin, cout, kernel_size=k, stride=stride, padding=p)


class SeVAEEncoder(nn.Module):
    """Depth (B,1,H,W) -> (mu, logvar), each (B, latent_dim)."""

    def __init__(self, geometry: SeVAEGeometry, latent_dim: int = LATENT_DIM) -> None:
        super().__init__()
        g = geometry
        self.latent_dim = latent_dim
        st, skip = g.encoder_strides, g.skip_strides
        self.stem0 = _conv(_STEM0, st[0])
        self.stem1 = _conv(_STEM1, st[1])
        self.b1_0 = _conv(_B1_0, st[2])
        self.b1_1 = _conv(_B1_1, st[3])
        self.b1_skip = _conv((*_B1_SKIP[:4], g.skip1_padding), skip[0])
        self.b2_0 = _conv(_B2_0, st[4])
        self.b2_1 = _conv(_B2_1, st[5])
        self.b2_skip = _conv((*_B2_SKIP[:4], g.skip2_padding), skip[1])
        self.head = _conv(_HEAD, st[6])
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
            for (cin, cout, k, _, _), s, p, op in zip(
                _DECODER, geometry.decoder_strides, geometry.decoder_padding, geometry.output_padding, strict=True
            )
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

    def __init__(
        self,
        height: int = PAPER_SIZE[0],
        width: int = PAPER_SIZE[1],
        latent_dim: int = LATENT_DIM,
        grids: str = "paper",
    ) -> None:
        super().__init__()
        self.geometry = geometry_for(height, width, grids)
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
