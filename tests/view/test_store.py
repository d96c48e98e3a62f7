from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from depthkit import viz
from depthkit.label.weights import WeightConfig
from depthkit.store.store import open_store
from depthkit.view import read_rrd, view_store
from depthkit.view.errors import ViewError
from depthkit.view.store import heat_scale, weight_heat, weight_levels
from tests.view.conftest import add_shard

CAM = "/shards/cam/camera"


def test_every_image_kind_reads_back_with_its_pixels_and_timelines(view_store_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "v.rrd"
    summary = view_store(view_store_path, out, frames="60:")
    assert summary.frames == {"cam": 10, "sim": 0}
    frames = read_rrd(out, "frame")
    ents = frames.entities()
    for kind in ("depth", "color", "valid", "instances", "weights"):
        assert f"{CAM}/{kind}" in ents
    assert "/shards/sim/camera/color" not in ents  # no colour there
    assert frames.rows(f"{CAM}/depth", "DepthImage:buffer") == list(range(60, 70))
    depth = frames.image(f"{CAM}/depth", "DepthImage", 63)
    assert depth.dtype == np.uint16 and depth.shape == (36, 48)
    assert depth[5, 40] == 1630 and depth[0, 0] == 0  # millimetres; invalid is 0
    color = frames.image(f"{CAM}/color", "Image", 63)
    assert color.shape == (36, 48, 3) and tuple(color[5, 5]) == (63, 200, 0)
    valid = frames.image(f"{CAM}/valid", "SegmentationImage", 63)
    assert valid[0, 0] == 0 and valid[5, 40] == 1
    inst = frames.image(f"{CAM}/instances", "SegmentationImage", 63)
    assert inst[3, 5] == 1 and inst[12, 22] == 2 and inst[30, 40] == 0
    levels = frames.image(f"{CAM}/weights", "SegmentationImage", 63)
    nu_rod = 6000.0 / 60.0  # 60 pixels > p_min: nu = W_const / p
    top = heat_scale(WeightConfig())
    expect = weight_levels(np.array([[nu_rod, 1.0]], np.float32), top)[0]
    assert levels[3, 5] == expect[0] == int(np.log(nu_rod) / np.log(top) * 255) and levels[12, 22] == 0
    ctx = frames.table.column(f"{CAM}/weights:AnnotationContext:context").to_pylist()[0][0]
    info = {c["class_id"]: c["class_description"]["info"] for c in ctx}
    rgb = weight_heat(np.array([[nu_rod]], np.float32), top)[0, 0]
    assert info[int(expect[0])]["color"] == int.from_bytes(bytes([*rgb.tolist(), 255]), "big")
    lo, hi = (float(v) for v in info[int(expect[0])]["label"].split()[1].split("-"))
    assert lo <= nu_rod <= hi  # the viewer names the weight under the cursor
    # a layout comes with it (one view per image), as a blueprint beside the recording
    from rerun.chunk import RrdReader

    assert len(RrdReader(str(out)).blueprints()) == 1
    # sensor time counts from the shard's first frame: 50 ms per frame
    times = read_rrd(out, "sensor_time")
    assert times.rows(f"{CAM}/depth", "DepthImage:buffer") == [f * 50_000_000 for f in range(60, 70)]


def test_the_camera_and_the_labels_travel_with_the_images(view_store_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "v.rrd"
    view_store(view_store_path, out, shards=["sim"])
    t = read_rrd(out, "frame")
    assert {e for e in t.entities() if e.startswith("/shards/cam")} == set()
    k = t.table.column("/shards/sim/camera:Pinhole:image_from_camera").to_pylist()[0][0]
    assert k[0] == pytest.approx(40.0) and k[4] == pytest.approx(41.0)  # fx, fy (column-major 3x3)
    assert k[6] == pytest.approx(24.0) and k[7] == pytest.approx(18.0)  # pixel centres at +0.5 in Rerun
    ctx = [
        c["class_description"]
        for c in t.table.column("/shards/sim/camera/instances:AnnotationContext:context").to_pylist()[0][0]
    ]
    labels = {c["info"]["id"]: c["info"]["label"] for c in ctx}
    assert labels[1] == "rod (thin)" and labels[2] == "box"
    colors = {c["info"]["id"]: c["info"]["color"] for c in ctx}
    assert colors[1] == int.from_bytes(bytes([255, 230, 0, 255]), "big")  # thin: yellow, as in the pictures
    assert t.rows("/shards/sim/camera/depth", "DepthImage:buffer") == list(range(5))


def test_a_heat_map_goes_from_black_to_the_top_of_the_scale() -> None:
    top = heat_scale(WeightConfig())
    assert top == pytest.approx(6000 / 41)
    assert weight_levels(np.array([[1.0, 15.0, top, 1000.0]], np.float32), top).tolist() == [
        [0, int(np.log(15) / np.log(top) * 255), 255, 255]
    ]
    heat = weight_heat(np.array([[1.0, top]], np.float32), top)
    assert tuple(heat[0, 0]) == tuple(viz.colorize_heat(np.array([[0.0]]), vmax=1.0)[0, 0])
    assert tuple(heat[0, 1]) == tuple(viz.colorize_heat(np.array([[1.0]]), vmax=1.0)[0, 0])


def test_bad_selections_are_one_clear_error(view_store_path: Path, tmp_path: Path) -> None:
    with pytest.raises(ViewError, match="no shard 'nope'"):
        view_store(view_store_path, tmp_path / "v.rrd", shards=["nope"])
    with pytest.raises(ViewError, match="--frames must be START:STOP"):
        view_store(view_store_path, tmp_path / "v.rrd", frames="a:b:c")
    with pytest.raises(ViewError, match=r"end in \.rrd"):
        view_store(view_store_path, tmp_path / "v.txt")
    with pytest.raises(ViewError, match="has no collision episodes"):
        view_store(view_store_path, tmp_path / "v.rrd", episodes="all")
    assert not (tmp_path / "v.rrd").exists() and not (tmp_path / "v.txt").exists()


@pytest.mark.parametrize(("frames", "shard"), [("0", "cam"), ("0:1", "cam"), (None, "one")])
def test_frame_0_alone_in_its_block_is_written(
    view_store_path: Path, tmp_path: Path, frames: str | None, shard: str
) -> None:
    """Frame 0 as the only wanted frame of its zarr shard: `--frames 0`, `0:1`, a one-frame shard."""
    if shard == "one":
        add_shard(open_store(view_store_path, mode="a"), "one", 1, color=True)
    out = tmp_path / "v.rrd"
    summary = view_store(view_store_path, out, shards=[shard], frames=frames)
    assert summary.frames == {shard: 1}
    t = read_rrd(out, "frame")
    assert t.rows(f"/shards/{shard}/camera/depth", "DepthImage:buffer") == [0]
    depth = t.image(f"/shards/{shard}/camera/depth", "DepthImage", 0)
    assert depth[5, 40] == 1000 and depth[0, 0] == 0
