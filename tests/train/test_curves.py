from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from depthkit.train.curves import line_chart, save_line_chart


def test_lines_are_drawn_in_their_colours_and_nans_skipped(tmp_path: Path) -> None:
    img = line_chart({"train": [3.0, 2.0, 1.0], "val": [math.nan, 2.5, 1.5]}, title="loss", log_y=True)
    assert img.dtype == np.uint8 and img.shape == (360, 560, 3)
    blue = np.all(img == (31, 119, 180), axis=-1).sum()
    orange = np.all(img == (255, 127, 14), axis=-1).sum()
    assert blue > 100 and orange > 50
    path = save_line_chart(tmp_path / "c.png", {"only": [1.0]})
    assert cv2.imread(str(path)) is not None


def test_empty_chart_is_just_axes() -> None:
    img = line_chart({"none": []})
    assert (img < 255).any() and not np.all(img == (31, 119, 180), axis=-1).any()
