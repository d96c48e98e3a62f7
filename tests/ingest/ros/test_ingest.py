from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from depthkit.geometry import Intrinsics, fit_frame
from depthkit.ingest.ros import IngestOptions, ingest_many, ingest_recording
from depthkit.samples.ros import write_demo_recording, write_recording
from depthkit.store import Store
from tests.conftest import REAL_BAG, needs_real_bag, tree_digest
from tests.ingest.ros.helpers import (
    PERIOD,
    START,
    K,
    as_units,
    colours,
    depth_metres,
    expected_colour,
    expected_depth,
    expected_intrinsics,
    small_store,
)


def _check_depth(store: Store, shard_id: str, source_m: list[np.ndarray]) -> None:
    shard = store.shard(shard_id)
    assert shard.n_frames == len(source_m)
    got = shard.read(["depth", "valid", "timestamp_ns"])
    depth_m = got["depth"].astype(np.float32) * np.float32(store.meta.depth_unit_m)
    for i, frame in enumerate(source_m):
        want, valid = expected_depth(frame)
        np.testing.assert_array_equal(got["valid"][i], valid)
        np.testing.assert_allclose(depth_m[i], want, atol=0.0006)
    assert got["valid"].any() and not got["valid"].all()
    np.testing.assert_array_equal(got["timestamp_ns"], START + (np.arange(len(source_m)) + 1) * PERIOD)
    intr = shard.intrinsics
    exp = expected_intrinsics()
    assert intr.fx == pytest.approx(exp.fx) and intr.cy == pytest.approx(exp.cy)


VARIANTS: list[tuple[str, dict[str, Any], str]] = [
    ("driver.bag", {"layout": "driver", "storage": "ros1"}, "ros"),
    ("driver_mono16.bag", {"layout": "driver", "storage": "ros1", "encoding": "mono16"}, "ros"),
    ("realsense.bag", {"layout": "realsense", "storage": "ros1"}, "realsense"),
    ("ros2_sqlite", {"layout": "driver", "storage": "sqlite3"}, "ros"),
    ("ros2_mcap", {"layout": "driver", "storage": "mcap"}, "ros"),
    ("realsense_ros2", {"layout": "realsense", "storage": "sqlite3"}, "realsense"),
    ("ros1_profile.mcap", {"layout": "driver", "storage": "mcap-ros1"}, "ros"),
    ("png.bag", {"layout": "driver", "storage": "ros1", "transport": "png"}, "ros"),
    ("rvl.bag", {"layout": "driver", "storage": "ros1", "transport": "rvl"}, "ros"),
    ("rvl_ros2", {"layout": "driver", "storage": "mcap", "transport": "rvl"}, "ros"),
]


@pytest.mark.parametrize(("name", "kw", "kind"), VARIANTS, ids=[v[0] for v in VARIANTS])
def test_variants_ingest_known_depth(tmp_path: Path, name: str, kw: dict[str, Any], kind: str) -> None:
    raw = as_units(depth_metres(4), 0.001)
    rec = write_recording(tmp_path / name, raw, intrinsics=K, **kw)
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, rec)
    assert not result.skipped and result.n_frames == 4
    shard = store.shard(result.shard_id)
    assert shard.kind == kind and shard.sha256 and shard.sequence
    assert shard.extra["depth_units_m"] == 0.001 and shard.extra["source_size"] == [48, 64]
    _check_depth(store, result.shard_id, [r * np.float32(0.001) for r in raw])


@pytest.mark.parametrize("where", ["file", "folder"])
def test_ros2_without_metadata_yaml(tmp_path: Path, where: str) -> None:
    raw = as_units(depth_metres(3), 0.001)
    rec = write_recording(tmp_path / "bag", raw, storage="sqlite3", intrinsics=K)
    (rec / "metadata.yaml").unlink()
    target = rec if where == "folder" else next(rec.glob("*.db3"))
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, target, IngestOptions(recover=True))  # refused without it: test_recover.py
    _check_depth(store, result.shard_id, [r * np.float32(0.001) for r in raw])


@pytest.mark.parametrize("transport", ["raw", "png", "rvl"])
def test_32fc1_metres_nan_invalid(tmp_path: Path, transport: str) -> None:
    frames = depth_metres(3)
    for f in frames:
        f[30, 5:9] = np.nan
        f[31, 5:9] = np.inf
        f[20:24, 40:48] = 0.0  # compressedDepth cannot carry depth beyond its depth_max
    rec = write_recording(tmp_path / f"f32_{transport}.bag", frames, transport=transport, intrinsics=K)  # type: ignore[arg-type]
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, rec)
    shard = store.shard(result.shard_id)
    assert shard.extra["depth_encoding"] == "32FC1" and shard.extra["depth_units_m"] is None
    if transport == "raw":
        _check_depth(store, result.shard_id, frames)
        return
    # inverse-depth quantisation: error grows with depth^2 (under 1 cm at 8 m with quantization 100)
    got = shard.read(["depth", "valid"])
    for i, frame in enumerate(frames):
        want, valid = expected_depth(np.nan_to_num(frame, nan=0.0, posinf=0.0))
        assert (got["valid"][i] == valid).mean() > 0.99
        both = got["valid"][i] & valid
        np.testing.assert_allclose(got["depth"][i][both] / 1000.0, want[both], atol=0.01)


def test_realsense_v249_trailing_depth_units_per_frame(tmp_path: Path) -> None:
    units = [0.0001, 0.0001, 0.0002]
    metres = depth_metres(3)
    raw = [np.round(m / u).astype(np.uint16) for m, u in zip([np.minimum(m, 6.0) for m in metres], units, strict=True)]
    rec = write_recording(
        tmp_path / "rs249.bag", raw, layout="realsense", depth_units_m=0.001, intrinsics=K, trailing_depth_units=units
    )
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, rec)
    shard = store.shard(result.shard_id)
    assert shard.extra["depth_units_from"] == "frame"
    assert shard.extra["depth_units_per_frame"] == [0.0001, 0.0002]
    _check_depth(store, result.shard_id, [r * np.float32(u) for r, u in zip(raw, units, strict=True)])


@pytest.mark.parametrize("storage", ["ros1", "sqlite3"])
def test_depth_units_option_and_flag(tmp_path: Path, storage: str) -> None:
    raw = as_units(depth_metres(2), 0.001)
    half = [r // 2 for r in raw]
    name = "rs.bag" if storage == "ros1" else "rs"
    rec = write_recording(
        tmp_path / name,
        half,
        layout="realsense",
        storage=storage,
        depth_units_m=0.002,
        intrinsics=K,  # type: ignore[arg-type]
    )
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, rec)
    assert store.shard(result.shard_id).extra["depth_units_m"] == 0.002
    assert store.shard(result.shard_id).extra["depth_units_from"] == "recording"
    _check_depth(store, result.shard_id, [(r // 2) * np.float32(0.002) for r in raw])
    drv = write_recording(tmp_path / "drv.bag", [r // 2 for r in raw], intrinsics=K)
    result = ingest_recording(store, drv, IngestOptions(depth_units_m=0.002))
    assert store.shard(result.shard_id).extra["depth_units_from"] == "flag"
    _check_depth(store, result.shard_id, [(r // 2) * np.float32(0.002) for r in raw])


@pytest.mark.parametrize(("transport", "encoding"), [("raw", "rgb8"), ("raw", "bgr8"), ("png", "rgb8")])
def test_colour_paired_by_nearest_stamp(tmp_path: Path, transport: str, encoding: str) -> None:
    raw = as_units(depth_metres(4), 0.001)
    rgb = colours(4)
    rec = write_recording(
        tmp_path / "c.bag",
        raw,
        intrinsics=K,
        color=rgb,
        color_offset_ns=PERIOD // 3,
        color_transport=transport,
        color_encoding=encoding,  # type: ignore[arg-type]
    )
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, rec)
    shard = store.shard(result.shard_id)
    assert shard.extra["color_paired"] == 4 and result.color_frames == 4
    got = shard.read(["color"])["color"]
    for i in range(4):
        np.testing.assert_array_equal(got[i], expected_colour(rgb[i]))


def test_colour_too_far_or_partial(tmp_path: Path) -> None:
    raw = as_units(depth_metres(4), 0.001)
    far = write_recording(tmp_path / "far.bag", raw, intrinsics=K, color=colours(1), color_offset_ns=-3 * PERIOD)
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, far)
    assert not store.shard(result.shard_id).has("color") and result.color_frames == 0
    # colour for the first two frames only, 0.4 periods late: frames 0 and 1 pair, 2 and 3 get black
    # (frame 2 is 0.6 periods from colour 1)
    part = write_recording(tmp_path / "part.bag", raw, intrinsics=K, color=colours(2), color_offset_ns=PERIOD * 4 // 10)
    result = ingest_recording(store, part)
    got = store.shard(result.shard_id).read(["color"])["color"]
    assert store.shard(result.shard_id).extra["color_paired"] == 2
    np.testing.assert_array_equal(got[1], expected_colour(colours(2)[1]))
    assert not got[2].any() and not got[3].any()


def test_every_max_frames_min_interval(tmp_path: Path) -> None:
    raw = as_units(depth_metres(10), 0.001)
    rec = write_recording(tmp_path / "r.bag", raw, intrinsics=K)
    store = small_store(tmp_path / "s.zarr")
    r = ingest_recording(store, rec, IngestOptions(every=3, max_frames=3))
    ts = store.shard(r.shard_id).read(["timestamp_ns"])["timestamp_ns"]
    np.testing.assert_array_equal(ts, START + (np.array([0, 3, 6]) + 1) * PERIOD)
    r = ingest_recording(store, rec, IngestOptions(min_interval_s=0.07, replace=True))
    ts = store.shard(r.shard_id).read(["timestamp_ns"])["timestamp_ns"]
    np.testing.assert_array_equal(ts, START + (np.array([0, 3, 6, 9]) + 1) * PERIOD)
    assert len(store.shard_ids()) == 1


def test_idempotent_skip_and_replace(tmp_path: Path) -> None:
    rec = write_recording(tmp_path / "r.bag", as_units(depth_metres(2), 0.001), intrinsics=K)
    store = small_store(tmp_path / "s.zarr")
    first = ingest_recording(store, rec)
    before = tree_digest(tmp_path / "s.zarr")
    again = ingest_recording(store, rec)
    assert again.skipped and again.shard_id == first.shard_id and "skipped" in again.message
    assert tree_digest(tmp_path / "s.zarr") == before
    replaced = ingest_recording(store, rec, IngestOptions(replace=True))
    assert not replaced.skipped and store.shard_ids() == [first.shard_id]


def test_intrinsics_flag_overrides_and_stretch(tmp_path: Path) -> None:
    rec = write_recording(tmp_path / "r.bag", as_units(depth_metres(1), 0.001), camera_info=False)
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, rec, IngestOptions(intrinsics=Intrinsics(*K), fit="stretch"))
    intr = store.shard(result.shard_id).intrinsics
    assert intr.fx == pytest.approx(40.0 * 48 / 64) and intr.fy == pytest.approx(41.0 * 27 / 48)


@needs_real_bag
def test_real_realsense_recording(tmp_path: Path) -> None:
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, REAL_BAG)
    shard = store.shard(result.shard_id)
    assert shard.kind == "realsense" and shard.n_frames == 2
    extra = shard.extra
    assert extra["depth_units_m"] == 0.001 and extra["depth_encoding"] == "mono16"
    assert extra["color_frames_in_recording"] == 1 and extra["fps"] == 6.0
    assert extra["source_size"] == [480, 640] and extra["distortion_model"] == "Brown Conrady"
    # the colour frame is 0.10 s from the nearest depth frame, more than half the 6 fps period
    assert extra["color_paired"] == 0 and not shard.has("color")
    scale = 48 / 640  # crop 640x480 to 640x360, then scale to 48x27
    assert shard.intrinsics.fx == pytest.approx(390.43145752 * scale, rel=1e-6)
    assert shard.intrinsics.fy == pytest.approx(390.43145752 * scale, rel=1e-6)
    got = shard.read(["depth", "valid", "timestamp_ns"])
    assert got["valid"].mean() > 0.3 and 0.2 < np.median(got["depth"][got["valid"]]) / 1000 < 10
    assert list(got["timestamp_ns"]) == [360_815_089_000, 360_981_765_000]


@needs_real_bag
def test_ingest_many_and_folder_of_bags(tmp_path: Path) -> None:
    folder = tmp_path / "bags"
    folder.mkdir()
    write_recording(folder / "a.bag", as_units(depth_metres(2, seed=1), 0.001), intrinsics=K)
    write_recording(folder / "b.bag", as_units(depth_metres(3, seed=2), 0.001), intrinsics=K)
    store = small_store(tmp_path / "s.zarr")
    lines: list[str] = []
    results = ingest_many(store, [folder, REAL_BAG], say=lines.append)
    assert [r.n_frames for r in results] == [2, 3, 2] and len(lines) == 4
    table = lines[-1].splitlines()
    assert table[0].split() == ["recording", "frames", "shard", "/", "reason"] and len(table) == 4
    assert table[3].startswith(str(REAL_BAG)) and table[3].split()[1:] == ["2", results[2].shard_id]
    results = ingest_many(store, [folder], say=lines.append)
    assert all(r.skipped for r in results)


def test_demo_recording_ingests(tmp_path: Path) -> None:
    bag = write_demo_recording(tmp_path / "demo.bag", n_frames=6)
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, bag)
    shard = store.shard(result.shard_id)
    assert shard.kind == "realsense" and shard.n_frames == 6 and shard.has("color")
    assert result.color_frames == 6


def test_a_copy_under_another_name_is_skipped(tmp_path: Path) -> None:
    rec = write_recording(tmp_path / "r.bag", as_units(depth_metres(1), 0.001), intrinsics=K)
    store = small_store(tmp_path / "s.zarr")
    ingest_recording(store, rec)
    shutil.copy(rec, tmp_path / "copy.bag")
    before = tree_digest(tmp_path / "s.zarr")
    assert ingest_recording(store, tmp_path / "copy.bag").skipped
    assert tree_digest(tmp_path / "s.zarr") == before


@pytest.mark.parametrize("far", ["clip", "invalid"])
def test_far_depth_clipped_or_invalid_zeros_stay_invalid(tmp_path: Path, far: str) -> None:
    frames = depth_metres(2)  # a patch at 12 m, beyond the store's 10 m, and holes (0)
    raw = as_units(frames, 0.001)
    rec = write_recording(tmp_path / "far.bag", raw, intrinsics=K)
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, rec, IngestOptions(far=far))  # type: ignore[arg-type]
    shard = store.shard(result.shard_id)
    assert shard.attrs["geometry"]["far"] == far
    got = shard.read(["depth", "valid"])
    for i, frame in enumerate(frames):
        want, valid = expected_depth(frame, far=far)
        np.testing.assert_array_equal(got["valid"][i], valid)
        np.testing.assert_allclose(got["depth"][i] / 1000.0, want, atol=0.0006)
    beyond = fit_frame(frames[0], Intrinsics(*K), got["depth"].shape[1:]).depth_m > 10.0
    holes = fit_frame(frames[0], Intrinsics(*K), got["depth"].shape[1:]).depth_m == 0
    assert beyond.any() and holes.any()
    assert not got["valid"][0][holes].any()  # sensor zeros are never made valid
    if far == "clip":
        assert got["valid"][0][beyond].all() and (got["depth"][0][beyond] == 10_000).all()
    else:
        assert not got["valid"][0][beyond].any()


def test_far_option_rejects_other_values(tmp_path: Path) -> None:
    from depthkit.errors import InputError

    with pytest.raises(InputError, match="--far must be clip or invalid, got 'drop'"):
        IngestOptions(far="drop").check()  # type: ignore[arg-type]


@pytest.mark.parametrize("transport", ["raw", "png", "rvl"])
def test_saturated_depth_is_stored_invalid_not_free_space(tmp_path: Path, transport: str) -> None:
    """65535, the largest 16UC1 value, is the sensor saying "no reading", not 65.5 m clipped to 10 m."""
    frames = depth_metres(2)
    raw = as_units(frames, 0.001)
    for r in raw:
        r[30:40, 4:20] = np.iinfo(np.uint16).max  # a saturated patch
        r[40:44, 30:40] = 0
        r[40:44, 30:40:2] = np.iinfo(np.uint16).max  # saturation mixed with holes only
    rec = write_recording(tmp_path / f"sat_{transport}.bag", raw, transport=transport, intrinsics=K)  # type: ignore[arg-type]
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, rec)
    got = store.shard(result.shard_id).read(["depth", "valid"])
    no_reading = [np.where(r == np.iinfo(np.uint16).max, 0, r) * np.float32(0.001) for r in raw]
    for i, frame in enumerate(no_reading):
        want, valid = expected_depth(frame)
        np.testing.assert_array_equal(got["valid"][i], valid)
        np.testing.assert_allclose(got["depth"][i] / 1000.0, want, atol=0.0006)
    saturated = fit_frame(no_reading[0], Intrinsics(*K), got["depth"].shape[1:]).depth_m == 0
    assert saturated.sum() >= 20 and not got["valid"][0][saturated].any()
