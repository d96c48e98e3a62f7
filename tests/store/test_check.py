"""``depthkit check``: every promise of the format, and exit 1 when one is broken."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr
from typer.testing import CliRunner

from cli.main import app
from depthkit.store import create_store
from depthkit.store.check import check_store
from tests.conftest import tree_digest
from tests.store.test_integrity import _flip, _index, _shard_file, reseal
from tests.store.test_store import write_shard

runner = CliRunner()


@pytest.fixture
def store_path(tmp_path: Path, rng) -> Path:
    path = tmp_path / "s.zarr"
    store = create_store(path, height=24, width=32)
    write_shard(store, "rec", 70, rng)
    write_shard(store, "two", 4, rng, color=False)
    return path


def test_clean_store_passes_and_check_changes_nothing(store_path: Path) -> None:
    before = tree_digest(store_path)
    r = runner.invoke(app, ["check", str(store_path), "--deep"])
    assert r.exit_code == 0, r.output
    assert "shards/rec" in r.output and "70" in r.output and "2 checked, 0 with problems (deep)" in r.output
    report = check_store(store_path, deep=True)
    assert [(row.path, row.frames, row.decoded) for row in report.rows] == [
        ("shards/rec", 70, 70),
        ("shards/two", 4, 4),
    ]
    assert tree_digest(store_path) == before


def test_deep_finds_each_damaged_frame_that_plain_check_cannot(store_path: Path) -> None:
    path = _shard_file(store_path, "rec", "depth", block=1)
    for j in (1, 4):
        offset, nbytes = _index(path)[j]
        _flip(path, int(offset + nbytes // 2))
    assert check_store(store_path).ok
    report = check_store(store_path, deep=True)
    assert not report.ok
    bad = {row.path: row for row in report.rows}
    assert bad["shards/two"].ok and bad["shards/rec"].decoded == 68
    assert [p.split(" (")[0] for p in bad["shards/rec"].problems] == [
        "depth: frame 65 is damaged",
        "depth: frame 68 is damaged",
    ]
    r = runner.invoke(app, ["check", str(store_path), "--deep"])
    assert r.exit_code == 1 and "depth: frame 65 is damaged" in r.output


def test_metadata_problems(store_path: Path) -> None:
    shard = store_path / "shards" / "two"
    frame = zarr.open_array(str(shard / "objects" / "frame"), mode="r+")
    values = np.asarray(frame[:])
    values[0] = 9  # the shard has 4 frames
    frame[:] = values
    g = zarr.open_group(str(store_path / "shards" / "rec"), mode="r+")
    attrs = dict(g.attrs["depthkit"])
    attrs["intrinsics"] = {"fx": -1}
    g.attrs["depthkit"] = attrs
    report = check_store(store_path)
    problems = {row.path: row.problems for row in report.rows}
    assert any("outside 0..3" in p for p in problems["shards/two"])
    assert any("intrinsics" in p for p in problems["shards/rec"])


def test_deep_checks_instance_rows_and_the_depth_valid_invariant(store_path: Path) -> None:
    valid = zarr.open_array(str(store_path / "shards" / "two" / "valid"), mode="r+")
    v = np.asarray(valid[:])
    v[2, 5, 5] = not v[2, 5, 5]
    valid[:] = v
    inst = zarr.open_array(str(store_path / "shards" / "two" / "instances"), mode="r+")
    i = np.asarray(inst[:])
    i[3, 0, 0] = 7
    inst[:] = i
    reseal(store_path, "two")  # as if a faulty writer had committed these arrays
    problems = {row.path: row.problems for row in check_store(store_path, deep=True).rows}
    assert problems["shards/two"] == [
        "depth: frame 2 is not 0 exactly where valid is false",
        "instances: frame 3 has ids [7] with no objects row",
    ]


def test_missing_array_and_wrong_shape(store_path: Path) -> None:
    import shutil

    shutil.rmtree(store_path / "shards" / "two" / "instances")
    ts = zarr.open_array(str(store_path / "shards" / "rec" / "timestamp_ns"), mode="r+")
    ts.resize((3,))
    problems = {row.path: row.problems for row in check_store(store_path).rows}
    assert "array instances is missing" in problems["shards/two"]
    assert any(p.startswith("timestamp_ns is int64 (3,)") for p in problems["shards/rec"])


def test_datapoint_indices_in_range(tmp_path: Path, rng) -> None:
    path = tmp_path / "e.zarr"
    store = create_store(path, height=8, width=8)
    write_shard(store, "ep0", 5, rng, color=False, root="episodes")
    dp = zarr.open_group(str(path), mode="r+").create_group("datapoints").create_group("set")
    m, horizon = 4, 3
    fields = {
        "episode": np.zeros(m, np.int32),
        "frame": np.array([0, 1, 4, 5], np.int32),  # episode ep0 has frames 0..4
        "state": np.zeros((m, 6), np.float32),
        "actions": np.zeros((m, horizon, 4), np.float32),
        "labels": np.zeros((m, horizon), np.float32),
        "flipped": np.zeros(m, bool),
        "padded": np.zeros(m, np.int32),
    }
    for name, values in fields.items():
        arr = dp.create_array(name, shape=values.shape, dtype=values.dtype, chunks=values.shape)
        arr[...] = values
    dp.attrs["depthkit"] = {"shards": ["ep0"], "n": m}
    rows = {row.path: row for row in check_store(path).rows}
    assert rows["episodes/ep0"].ok and rows["datapoints/set"].frames == 4
    assert rows["datapoints/set"].problems == ["1 frame indices beyond their episode's frames"]
    dp.attrs["depthkit"] = {"shards": ["ep0", "gone"], "n": m}
    rows = {row.path: row for row in check_store(path).rows}
    assert any("not in the store: ['gone']" in p for p in rows["datapoints/set"].problems)
