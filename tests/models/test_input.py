from __future__ import annotations

import numpy as np
import pytest
import torch

from depthkit.data.normalize import normalize_depth
from depthkit.geometry import fit_depth
from depthkit.models.input import batch_to_input, depth_to_input, resize_input


def test_halving_keeps_one_pixel_rods_valid_pixels_and_weights() -> None:
    depth = torch.full((1, 1, 4, 6), 0.8)
    valid = torch.ones_like(depth, dtype=torch.bool)
    weight = torch.ones_like(depth)
    depth[..., 1] = 0.2  # a one-pixel-wide rod at column 1
    weight[..., 1] = 50.0
    valid[..., 0:2, 4:6] = False  # an invalid 2x2 block
    valid[..., 2, 4] = False  # a partly invalid block
    depth[~valid] = 0.0
    d, v, w = resize_input(depth, valid, weight, (2, 3))
    assert d.shape == v.shape == w.shape == (1, 1, 2, 3)
    assert torch.allclose(d[..., 0], torch.tensor(0.2))  # nearest depth of the block: the rod
    assert torch.all(w[..., 0] == 50.0)
    assert not v[0, 0, 0, 2] and d[0, 0, 0, 2] == 0.0
    assert v[0, 0, 1, 2] and d[0, 0, 1, 2] == 0.8  # invalid zeros never win the min
    assert torch.all(v[..., :2])


def test_same_size_is_untouched() -> None:
    depth = torch.rand(2, 1, 5, 7)
    valid = depth > 0.3
    weight = torch.ones_like(depth)
    out = resize_input(depth, valid, weight, (5, 7))
    assert out[0] is depth


@pytest.mark.parametrize("size", [(3, 4), (7, 5), (2, 9), (5, 7)])
def test_any_factor_follows_fit_frames_footprints(size: tuple[int, int]) -> None:
    """Non-integer factors (and growing axes) resample exactly as the ingesters' `fit_depth`."""
    rng = np.random.default_rng(0)
    units = rng.integers(1, 9000, (3, 5, 7)).astype(np.uint16)
    units[rng.random(units.shape) < 0.3] = 0
    x = depth_to_input(units, depth_unit_m=0.001, max_depth_m=10.0, size=size)
    assert x.shape == (3, 1, *size) and x.dtype == torch.float32
    for i in range(3):
        fitted = fit_depth(units[i], size, fit="stretch")
        expect = normalize_depth(fitted, fitted > 0, 0.001, 10.0)
        np.testing.assert_array_equal(x[i, 0].numpy(), expect)


def test_a_one_pixel_rod_survives_a_non_integer_shrink() -> None:
    depth = torch.full((1, 1, 270, 480), 0.9)
    valid = torch.ones_like(depth, dtype=torch.bool)
    weight = torch.ones_like(depth)
    for col in (1, 2, 3, 100, 101, 479):  # every column position of a rod
        d = depth.clone()
        w = weight.clone()
        d[..., col] = 0.1
        w[..., col] = 7.0
        out, v, wt = resize_input(d, valid, w, (100, 177))
        assert bool(v.all())
        assert bool((out == 0.1).any(dim=-1).all()), col  # the rod is in every output row
        assert float(wt.max()) == 7.0


def test_integer_pooling_agrees_with_the_general_footprints() -> None:
    rng = np.random.default_rng(1)
    units = rng.integers(0, 9000, (2, 8, 12)).astype(np.uint16)
    x = depth_to_input(units, depth_unit_m=0.001, max_depth_m=10.0, size=(4, 6))
    for i in range(2):
        fitted = fit_depth(units[i], (4, 6), fit="stretch")
        np.testing.assert_array_equal(x[i, 0].numpy(), normalize_depth(fitted, fitted > 0, 0.001, 10.0))


def test_metres_masks_and_flips() -> None:
    depth_m = np.array([[0.0, 2.0, 4.0, np.nan], [1.0, 12.0, 5.0, 3.0]], np.float32)
    valid = depth_m <= 10.0  # e.g. a flight's range limit on top of the sensor's own
    x = depth_to_input(depth_m, valid, depth_unit_m=1.0, max_depth_m=10.0)
    np.testing.assert_allclose(x[0, 0].numpy(), [[0.0, 0.2, 0.4, 0.0], [0.1, 0.0, 0.5, 0.3]])
    flipped = depth_to_input(depth_m, valid, depth_unit_m=1.0, max_depth_m=10.0, flip=True)
    torch.testing.assert_close(flipped, torch.flip(x, dims=(-1,)))


def test_batches_go_to_the_device_at_the_model_size() -> None:
    batch = {
        "depth": torch.rand(2, 1, 6, 9),
        "valid": torch.ones(2, 1, 6, 9, dtype=torch.bool),
        "weight": torch.ones(2, 1, 6, 9),
    }
    d, v, w = batch_to_input(batch, (4, 5), torch.device("cpu"))
    assert d.shape == v.shape == w.shape == (2, 1, 4, 5)
    np.testing.assert_array_equal(d.numpy(), resize_input(batch["depth"], batch["valid"], batch["weight"], (4, 5))[0])


@pytest.mark.parametrize("size", [(2, 3), (3, 4)])  # equal footprints (pooling) and unequal ones
def test_a_dropped_rod_pixel_beside_valid_background_weighs_as_background(size: tuple[int, int]) -> None:
    """Weights come from valid pixels only: a rod pixel the sensor dropped must not turn the
    background pixel that wins its footprint into a thin-weighted one."""
    depth = torch.full((1, 1, 4, 6), 0.8)
    valid = torch.ones_like(depth, dtype=torch.bool)
    weight = torch.ones_like(depth)
    weight[..., 1] = 50.0  # a one-pixel-wide rod at column 1 ...
    valid[..., 1] = False  # ... that the sensor dropped everywhere
    depth[~valid] = 0.0
    d, v, w = resize_input(depth, valid, weight, size)
    assert torch.all(v) and torch.allclose(d, torch.tensor(0.8))
    assert torch.all(w == 1.0)
    valid[0, 0, 0, 1] = True  # one rod pixel kept: its footprint is thin again
    depth[0, 0, 0, 1] = 0.2
    d, v, w = resize_input(depth, valid, weight, size)
    assert int((w > 1).sum()) == 1 and float(w.max()) == 50.0
    assert float(d[w > 1]) == pytest.approx(0.2)
