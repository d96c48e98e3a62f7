from __future__ import annotations

import numpy as np
import pytest

from depthkit.geometry import Fit, Intrinsics, fit_depth, fit_frame, fit_image, fit_intrinsics


def project(intr: Intrinsics, x: float, y: float, z: float) -> tuple[float, float]:
    return intr.fx * x / z + intr.cx, intr.fy * y / z + intr.cy


def test_crop_keeps_aspect_and_intrinsics_project_points_right() -> None:
    src = Intrinsics(600.0, 600.0, 423.5, 239.5)  # 848x480
    out = fit_intrinsics(src, (480, 848), (270, 480), "crop")
    # 848/480 = 1.767 vs 480/270 = 1.778: rows are cropped
    assert out.fx == pytest.approx(600 * 480 / 848) and out.fy == pytest.approx(600 * 270 / 477)
    for x, y, z in [(0.3, -0.2, 2.0), (-1.0, 0.5, 4.0)]:
        u, v = project(src, x, y, z)
        u2, v2 = project(out, x, y, z)
        # the same ray lands at the scaled position in the output image
        assert u2 == pytest.approx((u + 0.5) * 480 / 848 - 0.5, abs=1e-6)
        assert v2 == pytest.approx((v - 1 + 0.5) * 270 / 477 - 0.5, abs=1e-6)


def test_stretch_scales_each_axis() -> None:
    src = Intrinsics(518.0, 519.0, 319.5, 239.5)
    out = fit_intrinsics(src, (480, 640), (270, 480), "stretch")
    assert out.fx == pytest.approx(518 * 0.75) and out.fy == pytest.approx(519 * 270 / 480)
    assert out.cx == pytest.approx(239.5) and out.cy == pytest.approx((239.5 + 0.5) * 270 / 480 - 0.5)


def test_one_pixel_rod_survives_848_to_480() -> None:
    depth = np.full((480, 848), 6.0, np.float32)
    inst = np.zeros((480, 848), np.uint16)
    for col in (101, 423, 846):  # odd columns, including near the border
        depth[:, col] = 2.0
        inst[:, col] = 7
    fitted = fit_frame(depth, Intrinsics(600, 600, 423.5, 239.5), (270, 480), instances=inst)
    assert fitted.depth_m.shape == (270, 480)
    rod_cols = np.where((fitted.depth_m == 2.0).all(axis=0))[0]
    assert len(rod_cols) == 3
    assert (fitted.instances[:, rod_cols] == 7).all()
    assert (fitted.instances[fitted.depth_m == 6.0] == 0).all()
    nearest = fit_frame(depth, Intrinsics(600, 600, 423.5, 239.5), (270, 480), resample="nearest")
    assert len(np.where((nearest.depth_m == 2.0).all(axis=0))[0]) < 3  # what mindepth protects against


def test_mindepth_ignores_invalid_and_marks_all_invalid_footprints() -> None:
    depth = np.zeros((4, 4), np.float32)
    depth[0, 0] = 3.0
    depth[1, 1] = np.nan
    depth[0, 1] = 0.0
    depth[2:, 2:] = 5.0
    depth[3, 3] = 4.0
    f = fit_frame(depth, Intrinsics(1, 1, 1.5, 1.5), (2, 2))
    assert f.depth_m.tolist() == [[3.0, 0.0], [0.0, 4.0]]
    assert f.valid.tolist() == [[True, False], [False, True]]


def test_color_follows_chosen_pixel_and_upscaling_works(rng) -> None:
    depth = rng.uniform(1, 5, (6, 8)).astype(np.float32)
    color = rng.integers(0, 255, (6, 8, 3)).astype(np.uint8)
    f = fit_frame(depth, Intrinsics(5, 5, 3.5, 2.5), (3, 4), color=color, fit="stretch")
    for y in range(3):
        for x in range(4):
            block = depth[2 * y : 2 * y + 2, 2 * x : 2 * x + 2]
            r, c = np.unravel_index(np.argmin(block), block.shape)
            assert f.depth_m[y, x] == block[r, c]
            assert (f.color[y, x] == color[2 * y + r, 2 * x + c]).all()
    up = fit_frame(depth, Intrinsics(5, 5, 3.5, 2.5), (12, 16), fit="stretch")
    assert up.depth_m.shape == (12, 16) and (up.depth_m[::2, ::2] == depth).all()


@pytest.mark.parametrize(
    ("src", "out", "fit"),
    [((480, 848), (270, 480), "crop"), ((480, 640), (270, 480), "stretch"), ((9, 7), (20, 30), "stretch")],
)
def test_raw_depth_and_colour_paths_follow_fit_frame(src: tuple[int, int], out: tuple[int, int], fit: Fit) -> None:
    """`fit_depth` (raw sensor units) keeps `fit_frame`'s depth; `fit_image` is its nearest rule."""
    rng = np.random.default_rng(3)
    raw = rng.integers(0, 5000, src, dtype=np.uint16)
    raw[rng.random(src) < 0.2] = 0  # holes
    raw[:, src[1] // 3] = 300  # a one-pixel rod
    intr = Intrinsics(300, 300, src[1] / 2, src[0] / 2)
    fitted = fit_frame(raw.astype(np.float32) * np.float32(0.001), intr, out, fit=fit)
    got = fit_depth(raw, out, fit=fit).astype(np.float32) * np.float32(0.001)
    np.testing.assert_array_equal(got, fitted.depth_m)
    floats = raw.astype(np.float32)
    floats[raw == 0] = np.nan
    np.testing.assert_array_equal(fit_depth(floats, out, fit=fit), fit_frame(floats, intr, out, fit=fit).depth_m)
    color = rng.integers(0, 255, (*src, 3), dtype=np.uint8)
    nearest = fit_frame(raw.astype(np.float32), intr, out, color=color, fit=fit, resample="nearest")
    np.testing.assert_array_equal(fit_image(color, out, fit=fit), nearest.color)
