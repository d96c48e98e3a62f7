from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from depthkit.errors import InputError
from depthkit.models import SeVAE, geometry_for, kl_divergence, parse_size, sevae_loss


def test_paper_geometry_matches_the_published_layers() -> None:
    g = geometry_for(270, 480)
    assert g.code_grid == (3, 6)
    assert g.flat == 2304
    assert g.decoder_grid == (9, 15)
    assert g.decoder_flat == 17280
    assert g.skip1_padding == (1, 1)
    assert g.skip2_padding == (2, 1)
    assert g.output_padding == ((0, 0), (0, 1), (0, 0), (0, 1), (0, 0))


@pytest.mark.parametrize("size", [(270, 480), (135, 240)])
def test_shapes_round_trip(size: tuple[int, int]) -> None:
    torch.manual_seed(0)
    model = SeVAE(*size)
    x = torch.rand(2, 1, *size)
    feats = model.encoder.features(x)
    assert feats.shape[1:] == (128, *model.geometry.code_grid)
    logits, mu, logvar = model(x)
    assert logits.shape == x.shape
    assert mu.shape == logvar.shape == (2, 128)
    assert model.encode(x).shape == (2, 128)
    rec = model.reconstruct(x)
    assert rec.min() >= 0 and rec.max() <= 1


def test_paper_model_flattens_to_2304() -> None:
    model = SeVAE(270, 480)
    assert model.encoder.features(torch.zeros(1, 1, 270, 480)).flatten(1).shape == (1, 2304)
    assert model.encoder.dense0.in_features == 2304
    assert model.decoder.dense1.out_features == 17280


def test_eval_mode_is_deterministic_and_uses_mu() -> None:
    torch.manual_seed(0)
    model = SeVAE(135, 240).eval()
    x = torch.rand(1, 1, 135, 240)
    a, mu, _ = model(x)
    b, _, _ = model(x)
    assert torch.equal(a, b)
    assert torch.allclose(a, model.decode(mu))


def test_unsupported_size_is_an_input_error() -> None:
    for size in ((20, 20), (540, 960)):  # too small to reach the paper's grids, and larger than the paper
        with pytest.raises(InputError, match="not supported"):
            geometry_for(*size)


@pytest.mark.parametrize("size", [(270, 480), (135, 240)])
def test_every_size_keeps_the_papers_grids_and_parameters(size: tuple[int, int]) -> None:
    """The half-size network is the paper's at half size: 2304 features into the dense layer,
    a 9x15 decoder start and 11.6 M parameters (not 256 features, 4x8 and 3.75 M)."""
    model = SeVAE(*size)
    g = model.geometry
    assert g.code_grid == (3, 6) and g.flat == 2304 and g.decoder_grid == (9, 15)
    x = torch.rand(1, 1, *size)
    assert model.encoder.features(x).flatten(1).shape == (1, 2304)
    assert model(x)[0].shape == x.shape
    assert sum(p.numel() for p in model.parameters()) == pytest.approx(11.57e6, rel=1e-3)


def test_strided_grids_rebuild_the_network_checkpoints_had_before() -> None:
    g = geometry_for(135, 240, "strided")
    assert g.code_grid == (1, 2) and g.decoder_grid == (4, 8)
    assert g.output_padding == ((0, 0), (1, 0), (2, 0), (0, 1), (1, 0))
    model = SeVAE(135, 240, grids="strided")
    assert model(torch.rand(1, 1, 135, 240))[0].shape == (1, 1, 135, 240)
    assert geometry_for(270, 480, "strided") == replace(geometry_for(270, 480), grids="strided")


def test_parse_size() -> None:
    assert parse_size("135x240") == (135, 240)
    with pytest.raises(InputError):
        parse_size("135*240")


def test_kl_of_standard_normal_is_zero_and_matches_closed_form() -> None:
    mu = torch.zeros(3, 4)
    logvar = torch.zeros(3, 4)
    assert torch.allclose(kl_divergence(mu, logvar), torch.zeros(3))
    mu = torch.tensor([[1.0, -2.0]])
    logvar = torch.tensor([[math.log(4.0), 0.0]])
    # 0.5 * sum(sigma^2 + mu^2 - 1 - log sigma^2) = 0.5 * ((4 + 1 - 1 - log 4) + (1 + 4 - 1 - 0))
    expected = 0.5 * ((4 + 1 - 1 - math.log(4.0)) + 4.0)
    assert kl_divergence(mu, logvar).item() == pytest.approx(expected)


def test_loss_against_hand_computation() -> None:
    x = torch.tensor([[[[0.5, 1.0], [0.0, 0.25]]]])  # (1,1,2,2)
    logits = torch.zeros_like(x)  # reconstruction 0.5 everywhere
    valid = torch.tensor([[[[True, True], [False, True]]]])
    weight = torch.tensor([[[[1.0, 10.0], [3.0, 2.0]]]])
    mu = torch.tensor([[1.0, 0.0]])
    logvar = torch.zeros(1, 2)
    # recon: (0)^2*1 + (0.5)^2*10 + invalid + (0.25)^2*2 = 2.5 + 0.125
    recon = 2.625
    kl = 0.5  # 0.5 * mu^2
    beta_norm = 1.0 * 2 / 4
    terms = sevae_loss(logits, x, valid, weight, mu, logvar, beta=1.0)
    assert terms.recon.item() == pytest.approx(recon)
    assert terms.kl.item() == pytest.approx(kl)
    assert terms.total.item() == pytest.approx(recon + beta_norm * kl)
    vanilla = sevae_loss(logits, x, valid, None, mu, logvar, beta=2.0)
    assert vanilla.recon.item() == pytest.approx(0.25 + 0.0625)
    assert vanilla.total.item() == pytest.approx(0.3125 + 2.0 * 2 / 4 * kl)


def test_loss_is_a_batch_mean() -> None:
    torch.manual_seed(0)
    x = torch.rand(2, 1, 3, 3)
    logits = torch.randn(2, 1, 3, 3)
    valid = torch.ones_like(x, dtype=torch.bool)
    mu, logvar = torch.randn(2, 5), torch.randn(2, 5)
    both = sevae_loss(logits, x, valid, None, mu, logvar).total
    each = [
        sevae_loss(logits[i : i + 1], x[i : i + 1], valid[i : i + 1], None, mu[i : i + 1], logvar[i : i + 1]).total
        for i in range(2)
    ]
    assert both.item() == pytest.approx((each[0] + each[1]).item() / 2)
