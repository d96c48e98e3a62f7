from __future__ import annotations

import numpy as np

from depthkit.label.candidates import thin_candidates

FX = 252.9
H, W = 270, 480


def wall(depth_m: float = 5.0) -> np.ndarray:
    return np.full((H, W), depth_m, np.float32)


def test_a_rod_broken_by_dropouts_is_one_proposal() -> None:
    depth = wall()
    depth[30:240, 200:202] = 2.0
    for y in range(50, 240, 30):  # blotches of 6 rows without depth, as stereo matchers lose thin objects
        depth[y : y + 6, 200:202] = 0.0
    labels, widths = thin_candidates(depth, FX, max_depth_m=10.0)
    assert widths.size == 1
    rod = depth == 2.0
    assert (labels[rod] == 1).all() and not labels[~rod].any()


def test_rods_at_different_depths_side_by_side_stay_apart() -> None:
    depth = wall(8.0)
    depth[30:240, 200:202] = 2.0
    depth[30:240, 206:208] = 4.0  # 4 px to the right, twice as far
    labels, widths = thin_candidates(depth, FX, max_depth_m=10.0)
    assert widths.size == 2
    assert len(np.unique(labels[:, 200:202][labels[:, 200:202] > 0])) == 1
    assert labels[100, 200] != labels[100, 206]


def test_a_rod_one_pixel_wider_than_the_threshold_by_rasterisation_is_found() -> None:
    # 3 px at 4.45 m is 5.3 cm by pixel count: a 5 cm rod rendered or seen one pixel wide too many
    depth = wall(9.0)
    depth[30:240, 100:103] = 4.45
    _, widths = thin_candidates(depth, FX, max_depth_m=10.0)
    assert widths.size == 1
    depth[30:240, 100:106] = 4.45  # 6 px: 10 cm, not thin
    assert thin_candidates(depth, FX, max_depth_m=10.0)[1].size == 0


def test_a_sliver_along_the_edge_of_a_surface_is_no_proposal() -> None:
    # a floor whose far edge (one row nearer than the sky) would open into a one-pixel strip
    depth = np.full((H, W), 10.0, np.float32)  # the sky at the range limit
    rows = np.arange(150, H)
    depth[rows] = np.linspace(9.8, 2.0, rows.size, dtype=np.float32)[:, None]
    depth[150, ::3] = 10.0  # a ragged edge
    labels, widths = thin_candidates(depth, FX, max_depth_m=10.0)
    assert widths.size == 0 and not labels.any()


def test_pixels_at_the_range_limit_are_background() -> None:
    depth = wall(10.0)
    depth[30:240, 200:202] = 3.0
    depth[100:102, :] = 10.0  # a line of sky is no thin obstacle
    labels, widths = thin_candidates(depth, FX, max_depth_m=10.0)
    assert widths.size == 1 and (labels[depth == 10.0] == 0).all()
