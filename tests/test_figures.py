"""The shared picture conventions: PNG metadata, exact sizes, labels beside pixels, scale bars."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from depthkit import figures
from depthkit.viz import colorize_depth


def test_a_figure_is_written_at_its_pixel_size_with_title_and_description(tmp_path: Path) -> None:
    fig = figures.new_figure(640, 360)
    fig.add_subplot().plot([0, 1], [1, 0])
    out = figures.save_figure(tmp_path / "f.png", fig, title="a chart", description="what it shows")
    with Image.open(out) as im:
        assert im.size == (640, 360)
        assert im.text["Title"] == "a chart" and im.text["Description"] == "what it shows"


def test_a_picture_without_a_title_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="title"):
        figures.save_image(tmp_path / "x.png", np.zeros((4, 4, 3), np.uint8), title=" ")
    assert not (tmp_path / "x.png").exists()


def test_an_image_keeps_its_pixels_and_gets_metadata(tmp_path: Path) -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    out = figures.save_image(tmp_path / "s.png", rgb, title="sheet", description="ν weights")
    with Image.open(out) as im:
        assert im.text["Title"] == "sheet" and im.text["Description"] == "ν weights"
        np.testing.assert_array_equal(np.asarray(im.convert("RGB")), rgb)


def test_a_label_sits_on_a_band_above_the_tile_in_a_readable_size() -> None:
    tile = np.full((135, 240, 3), 90, np.uint8)
    out = figures.draw_label(tile, "seq0[12] depth")
    band = figures.label_band_height(135)
    assert out.shape == (135 + band, 240, 3)
    np.testing.assert_array_equal(out[band:], tile)  # the label hides no pixel of the picture
    white_rows = np.flatnonzero((out[:band] > 200).all(axis=-1).any(axis=1))
    assert white_rows.size and white_rows.max() - white_rows.min() >= 9  # glyphs at least 10 px tall


def test_a_long_label_is_fitted_into_its_tile() -> None:
    out = figures.draw_label(np.zeros((60, 80, 3), np.uint8), "a label far too long for this narrow tile")
    band = figures.label_band_height(60)
    assert not (out[:band, -3:] > 200).any()


def test_the_depth_scale_bar_shows_the_depth_colours_from_near_to_far() -> None:
    bar = figures.depth_scale_bar(600, 10.0)
    assert bar.shape[1] == 600 and bar.dtype == np.uint8
    lut = figures.depth_lut()
    ramp_row = bar[12]
    assert (ramp_row == lut[0]).all(axis=-1).any() and (ramp_row == lut[-1]).all(axis=-1).any()
    near = colorize_depth(np.array([[0.0]]), 10.0, np.array([[True]]))[0, 0]
    far = colorize_depth(np.array([[10.0]]), 10.0)[0, 0]
    np.testing.assert_array_equal(lut[[0, -1]], [near, far])


def test_the_matplotlib_depth_colours_are_the_contact_sheets_colours() -> None:
    cmap = figures.depth_colormap()
    lut = figures.depth_lut()
    np.testing.assert_allclose(np.asarray(cmap(np.linspace(0, 1, 256)))[:, :3] * 255, lut, atol=1)
    assert tuple(cmap(np.ma.masked_array([1.0], mask=[True]))[0][:3]) == (0.0, 0.0, 0.0)
