from __future__ import annotations

import torch

from depthkit.train.data import resize_batch


def test_halving_keeps_one_pixel_rods_valid_pixels_and_weights() -> None:
    depth = torch.full((1, 1, 4, 6), 0.8)
    valid = torch.ones_like(depth, dtype=torch.bool)
    weight = torch.ones_like(depth)
    depth[..., 1] = 0.2  # a one-pixel-wide rod at column 1
    weight[..., 1] = 50.0
    valid[..., 0:2, 4:6] = False  # an invalid 2x2 block
    valid[..., 2, 4] = False  # a partly invalid block
    depth[~valid] = 0.0
    d, v, w = resize_batch(depth, valid, weight, (2, 3))
    assert d.shape == v.shape == w.shape == (1, 1, 2, 3)
    assert torch.allclose(d[..., 0], torch.tensor(0.2))  # nearest depth of the block: the rod
    assert torch.all(w[..., 0] == 50.0)
    assert not v[0, 0, 0, 2] and d[0, 0, 0, 2] == 0.0
    assert v[0, 0, 1, 2] and d[0, 0, 1, 2] == 0.8  # invalid zeros never win the min
    assert torch.all(v[..., :2])


def test_same_size_is_untouched_and_other_sizes_use_nearest() -> None:
    depth = torch.rand(2, 1, 5, 7)
    valid = depth > 0.3
    weight = torch.ones_like(depth)
    out = resize_batch(depth, valid, weight, (5, 7))
    assert out[0] is depth
    d, v, _ = resize_batch(depth, valid, weight, (3, 4))
    assert d.shape == (2, 1, 3, 4) and v.dtype == torch.bool
