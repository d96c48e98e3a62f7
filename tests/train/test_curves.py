from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PIL import Image

from depthkit.train.curves import CHART_SIZE, line_chart, line_figure, save_line_chart


def test_lines_are_drawn_in_their_colours_and_nans_skipped(tmp_path: Path) -> None:
    img = line_chart({"train": [3.0, 2.0, 1.0], "val": [math.nan, 2.5, 1.5]}, title="loss", log_y=True)
    assert img.dtype == np.uint8 and img.shape == (*CHART_SIZE, 3)
    blue = np.all(img == (31, 119, 180), axis=-1).sum()
    orange = np.all(img == (255, 127, 14), axis=-1).sum()
    assert blue > 100 and orange > 50


def test_saved_chart_has_its_size_and_says_what_it_is(tmp_path: Path) -> None:
    path = save_line_chart(
        tmp_path / "c.png", {"bce": [0.5, 0.4], "auc": [0.7, 0.8]}, x=[1, 2], xlabel="horizon step", title="CPN steps"
    )
    with Image.open(path) as im:
        assert im.size == (CHART_SIZE[1], CHART_SIZE[0])
        assert im.text["Title"] == "CPN steps"
        assert "bce, auc against horizon step" in im.text["Description"]


def test_legend_sits_outside_the_data() -> None:
    """The legend lies right of the axes, so no curve hides under it (it used to cover the AUC curves)."""
    fig = line_figure({"precision": [0.0, 1.0], "auc": [1.0, 0.0], "f1": [0.5, 0.5]}, title="steps")
    fig.canvas.draw()
    (legend,) = fig.legends
    (ax,) = fig.axes
    assert legend.get_window_extent().x0 >= ax.get_window_extent().x1


def test_empty_chart_is_just_axes() -> None:
    img = line_chart({"none": []})
    blue = np.flatnonzero(np.all(img == (31, 119, 180), axis=-1).any(axis=0))
    assert (img < 255).any() and (blue.size == 0 or blue.min() > 0.75 * img.shape[1])  # the legend swatch only
