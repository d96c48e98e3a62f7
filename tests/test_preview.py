"""The store's contact sheet: its size, its labels beside the pixels, its scale bars and title."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from depthkit import figures
from depthkit.preview import preview
from depthkit.store import open_store
from depthkit.viz import colorize_depth, resize
from tests.label.helpers import synthetic_store


def test_contact_sheet_size_scale_bars_and_title(tmp_path: Path) -> None:
    synthetic_store(tmp_path / "s.zarr", "rec", n=2)
    store = open_store(tmp_path / "s.zarr")
    out = preview(store, tmp_path / "p.png", n=2, tile_height=135)
    band = figures.label_band_height(135)
    bar = figures.depth_scale_bar(964, store.meta.max_depth_m)
    with Image.open(out) as im:
        sheet = np.asarray(im.convert("RGB"))
        assert im.text["Title"] == f"depthkit preview of {store.path}"
        assert "valid mask" in im.text["Description"]
    # 2 frames in one column, 4 tiles of 240 px each a row; 2 px gaps; a label band on every tile;
    # then the depth and the weight scale bars
    assert sheet.shape[:2] == (2 * (135 + band + 2) + 2 + 2 * bar.shape[0], 4 * 240 + 4)
    np.testing.assert_array_equal(sheet[2 * (135 + band + 2) + 2 :][: bar.shape[0]], bar)
    # the depth tile is the depth as it is: the label is above it, not drawn into it
    arrays = store.shard("rec").read(["depth", "valid"], 0, 1)
    depth = arrays["depth"][0].astype(np.float32) * store.meta.depth_unit_m
    tile = resize(colorize_depth(depth, store.meta.max_depth_m, arrays["valid"][0]), 135)
    np.testing.assert_array_equal(sheet[2 + band : 2 + band + 135, 2 : 2 + 240], tile)
