from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from depthkit.label import measure_width_m, measure_width_px

FX = 252.9


def draw_rod(
    h: int, w: int, diameter_m: float, depth_m: float, angle_rad: float = 0.0, fx: float = FX
) -> tuple[np.ndarray, np.ndarray]:
    """A straight rod of the given diameter at the given depth in front of a wall at 8 m."""
    yy, xx = np.mgrid[:h, :w].astype(np.float64)
    width_px = diameter_m * fx / depth_m
    dist = np.abs((xx - w / 2) * math.cos(angle_rad) + (yy - h / 2) * math.sin(angle_rad))
    mask = dist < width_px / 2
    depth = np.where(mask, depth_m, 8.0).astype(np.float32)
    return mask, depth


# rods at least 3 pixels wide: below that, whole-pixel rounding alone exceeds 15 %
RODS = [
    (d, z, a)
    for d in (0.01, 0.025, 0.04, 0.1)
    for z in (0.5, 1.0, 2.0, 4.0)
    for a in (0.0, 0.4, 1.1)
    if d * FX / z >= 3
]


@pytest.mark.parametrize(("diameter_m", "depth_m", "angle_rad"), RODS)
def test_drawn_rods_within_15_percent(diameter_m: float, depth_m: float, angle_rad: float) -> None:
    mask, depth = draw_rod(270, 480, diameter_m, depth_m, angle_rad)
    got = measure_width_m(mask, depth, FX)
    assert abs(got - diameter_m) / diameter_m < 0.15, (got, diameter_m)


def test_noisy_depth_uses_the_median() -> None:
    rng = np.random.default_rng(3)
    mask, depth = draw_rod(270, 480, 0.03, 1.5)
    noisy = depth * rng.normal(1.0, 0.02, depth.shape).astype(np.float32)
    assert abs(measure_width_m(mask, noisy, FX) - 0.03) / 0.03 < 0.15


def test_pixels_beyond_range_are_ignored() -> None:
    mask, depth = draw_rod(270, 480, 0.03, 1.5)
    far = depth.copy()
    far[:200][mask[:200]] = 50.0  # most of the rod "beyond range"
    assert abs(measure_width_m(mask, far, FX, max_depth_m=10.0) - 0.03) / 0.03 < 0.15
    assert measure_width_m(mask, far, FX) > 0.3  # counted, they would dominate the median
    assert math.isnan(measure_width_m(mask, np.zeros_like(depth), FX))
    assert math.isnan(measure_width_m(np.zeros_like(mask), depth, FX))


def test_pixel_widths_of_bands() -> None:
    for n in range(1, 12):
        band = np.zeros((40, 40), bool)
        band[:, 10 : 10 + n] = True
        assert measure_width_px(band) == n
    assert measure_width_px(np.zeros((5, 5), bool)) == 0.0
    edge = np.zeros((40, 40), bool)
    edge[:, :3] = True  # cut lengthwise by the image edge: as wide as what shows
    assert measure_width_px(edge) == 3


def test_width_is_exact_and_repeatable() -> None:
    """The width is the root of a whole number of squared half pixels, the same on every call."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        mask = np.zeros((120, 200), np.uint8)
        cv2.ellipse(
            mask,
            (100, 60),
            (int(rng.integers(5, 90)), int(rng.integers(2, 50))),
            float(rng.uniform(0, 180)),
            0,
            360,
            1,
            -1,
        )
        first = measure_width_px(mask)
        assert abs(first**2 - round(first**2)) < 1e-9
        assert all(measure_width_px(mask) == first for _ in range(3))
