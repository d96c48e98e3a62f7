from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import zarr

from depthkit.errors import ShardExistsError, StoreError, StoreNotFoundError, StoreVersionError
from depthkit.geometry import Intrinsics
from depthkit.store import ShardWriter, Source, create_store, open_store, quantize_depth
from tests.conftest import tree_digest

INTR = Intrinsics(252.9, 252.9, 239.5, 134.5)
SHA = "ab" * 32


def write_shard(store, shard_id: str, n: int, rng: np.random.Generator, color: bool = True, **kw) -> dict:
    h, w = store.meta.height, store.meta.width
    depth = rng.uniform(0.2, 9.0, (n, h, w)).astype(np.float32)
    depth[:, :3, :] = 0.0  # invalid rows
    inst = rng.integers(0, 3, (n, h, w)).astype(np.uint16)  # every id has its objects row
    rgb = rng.integers(0, 256, (n, h, w, 3)).astype(np.uint8)
    with ShardWriter(
        store,
        shard_id,
        source=Source("sim", f"test://{shard_id}", SHA),
        sequence=shard_id,
        intrinsics=INTR,
        with_color=color,
        **kw,
    ) as writer:
        for i in range(n):
            writer.append(depth[i], timestamp_ns=1000 + i, instances=inst[i], color=rgb[i] if color else None)
            writer.add_object(i, 1, pixels=int((inst[i] == 1).sum()), width_m=0.02, thin=True, label="rod")
            writer.add_object(i, 2, pixels=int((inst[i] == 2).sum()), width_m=1.0, thin=False, label="wall")
        writer.commit()
    return {"depth": depth, "instances": inst, "color": rgb}


def test_round_trip_every_array_and_attribute(tmp_path: Path, rng) -> None:
    store = create_store(tmp_path / "s.zarr", height=36, width=64, max_depth_m=10.0)
    data = write_shard(store, "rec-1", 70, rng)  # more than one zarr shard
    ro = open_store(tmp_path / "s.zarr")
    assert ro.meta.height == 36 and ro.meta.width == 64 and ro.meta.depth_unit_m == 0.001
    assert ro.shard_ids() == ["rec-1"]
    shard = ro.shard("rec-1")
    assert shard.n_frames == 70 and shard.kind == "sim" and shard.sequence == "rec-1"
    assert shard.intrinsics == INTR and shard.sha256 == SHA
    got = shard.read(["depth", "valid", "instances", "color", "timestamp_ns"])
    expect_u16, expect_valid = quantize_depth(data["depth"], 0.001, 10.0)
    np.testing.assert_array_equal(got["depth"], expect_u16)
    np.testing.assert_array_equal(got["valid"], expect_valid)
    assert not got["valid"][:, :3].any() and (got["depth"][:, :3] == 0).all()
    np.testing.assert_array_equal(got["depth"] == 0, ~got["valid"])  # the format's invariant
    np.testing.assert_array_equal(got["instances"], np.where(expect_valid, data["instances"], 0))
    np.testing.assert_array_equal(got["color"], data["color"])
    np.testing.assert_array_equal(got["timestamp_ns"], 1000 + np.arange(70))
    np.testing.assert_allclose(shard.depth_m(5, 6)[0][expect_valid[5]], data["depth"][5][expect_valid[5]], atol=5e-4)
    obj = shard.objects()
    assert len(obj["frame"]) == 140
    assert list(obj["label"][:2]) == ["rod", "wall"] and obj["thin"][0] and not obj["thin"][1]
    assert obj["frame"].dtype == np.int32 and obj["instance"].dtype == np.uint16 and obj["width_m"].dtype == np.float32
    assert shard.labeled_frames() == 70
    arr = zarr.open_array(str(tmp_path / "s.zarr" / "shards" / "rec-1" / "depth"), mode="r")
    assert arr.chunks == (1, 36, 64) and arr.shards == (64, 36, 64)


def test_quantize_marks_out_of_range_invalid() -> None:
    d = np.array([0.0, np.nan, np.inf, -1.0, 0.0004, 0.5, 10.0, 10.2], np.float32)
    units, valid = quantize_depth(d, 0.001, 10.0)
    assert valid.tolist() == [False, False, False, False, False, True, True, False]
    assert units.tolist() == [0, 0, 0, 0, 0, 500, 10000, 0]


def test_schema_validation_rejects_bad_root(tmp_path: Path) -> None:
    create_store(tmp_path / "s.zarr")
    g = zarr.open_group(str(tmp_path / "s.zarr"), mode="r+")
    attrs = dict(g.attrs["depthkit"])
    attrs["height"] = -4
    g.attrs["depthkit"] = attrs
    with pytest.raises(StoreError, match="height"):
        open_store(tmp_path / "s.zarr")


def test_open_errors_name_the_path(tmp_path: Path) -> None:
    with pytest.raises(StoreNotFoundError, match="no such store"):
        open_store(tmp_path / "missing")
    zarr.open_group(str(tmp_path / "plain"), mode="w")
    with pytest.raises(StoreError, match="not a depthkit store"):
        open_store(tmp_path / "plain")
    create_store(tmp_path / "new")
    g = zarr.open_group(str(tmp_path / "new"), mode="r+")
    g.attrs["depthkit"] = dict(g.attrs["depthkit"]) | {"version": 99}
    with pytest.raises(StoreVersionError, match="newer"):
        open_store(tmp_path / "new")


def test_read_only_open_never_modifies(tmp_path: Path, rng) -> None:
    store = create_store(tmp_path / "s.zarr", height=16, width=24)
    write_shard(store, "a", 3, rng)
    before = tree_digest(tmp_path / "s.zarr")
    ro = open_store(tmp_path / "s.zarr")
    ro.shard("a").read(["depth", "valid"])
    with pytest.raises(StoreError, match="read-only"):
        ShardWriter(ro, "b", source=Source("sim", "x", SHA), sequence="b", intrinsics=INTR)
    with pytest.raises(StoreError):
        ro.remove_shard("a")
    assert tree_digest(tmp_path / "s.zarr") == before


def test_duplicate_and_replace(tmp_path: Path, rng) -> None:
    store = create_store(tmp_path / "s.zarr", height=8, width=8)
    write_shard(store, "a", 2, rng)
    with pytest.raises(ShardExistsError):
        write_shard(store, "a", 2, rng)
    write_shard(store, "a", 5, rng, replace=True)
    assert open_store(tmp_path / "s.zarr").shard("a").n_frames == 5
    assert store.stale_staging() == []


def test_error_inside_writer_leaves_nothing(tmp_path: Path, rng) -> None:
    store = create_store(tmp_path / "s.zarr", height=8, width=8)
    before = tree_digest(tmp_path / "s.zarr")
    with (
        pytest.raises(RuntimeError),
        ShardWriter(store, "x", source=Source("sim", "x", SHA), sequence="x", intrinsics=INTR) as w,
    ):
        for i in range(70):
            w.append(np.ones((8, 8), np.float32), timestamp_ns=i)
        raise RuntimeError("source broke")
    assert store.shard_ids() == [] and store.stale_staging() == []
    assert tree_digest(tmp_path / "s.zarr") == before


WRITER = textwrap.dedent(
    """
    import sys, time, numpy as np
    from depthkit.geometry import Intrinsics
    from depthkit.store import ShardWriter, Source, open_store
    store = open_store(sys.argv[1], "a")
    n, pause = int(sys.argv[3]), float(sys.argv[4])
    w = ShardWriter(store, sys.argv[2], source=Source("sim", "x", "cd" * 32), sequence=sys.argv[2],
                    intrinsics=Intrinsics(10, 10, 4, 4))
    for i in range(n):
        w.append(np.full((32, 32), 1.0 + i * 0.01, np.float32), timestamp_ns=i)
        if i == 70:
            print("midway", flush=True)
        time.sleep(pause)
    w.commit()
    print("committed", flush=True)
    """
)


def _spawn(tmp_path: Path, *args: str) -> subprocess.Popen[str]:
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    return subprocess.Popen([sys.executable, str(script), *args], stdout=subprocess.PIPE, text=True, env=env)


def test_kill_9_mid_shard_leaves_store_valid(tmp_path: Path, rng) -> None:
    path = tmp_path / "s.zarr"
    store = create_store(path, height=32, width=32)
    write_shard(store, "kept", 2, rng)
    proc = _spawn(tmp_path, str(path), "victim", "100000", "0.001")
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "midway"
    time.sleep(0.2)
    proc.kill()
    proc.wait()
    after = open_store(path)
    assert after.shard_ids() == ["kept"]
    assert after.shard("kept").read(["depth"])["depth"].shape == (2, 32, 32)
    assert len(after.stale_staging()) == 1  # invisible to readers, reported by `info`


def test_two_concurrent_writers_both_commit(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    create_store(path, height=32, width=32)
    procs = [_spawn(tmp_path, str(path), name, "150", "0.002") for name in ("one", "two")]
    outs = [p.communicate(timeout=120)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs) and all("committed" in o for o in outs)
    store = open_store(path)
    assert store.shard_ids() == ["one", "two"]
    for sid in ("one", "two"):
        depth = store.shard(sid).depth_m()
        np.testing.assert_allclose(depth[:, 0, 0], 1.0 + np.arange(150) * 0.01, atol=6e-4)


def test_summary_counts(tmp_path: Path, rng) -> None:
    from depthkit.store.summary import summarize

    store = create_store(tmp_path / "s.zarr", height=16, width=16)
    write_shard(store, "a", 3, rng)
    s = summarize(open_store(tmp_path / "s.zarr"))
    assert s["frames"] == 3 and s["kinds"]["sim"]["frames"] == 3 and s["labeled_frames"] == 3
    assert s["bytes_on_disk"] > 0 and s["compression_ratio"] > 0
    json.dumps(s)


def test_migrate_current_store_is_a_no_op_and_newer_is_refused(tmp_path: Path) -> None:
    from depthkit.store import VERSION
    from depthkit.store.migrate import migrate

    create_store(tmp_path / "s.zarr")
    before = tree_digest(tmp_path / "s.zarr")
    assert migrate(tmp_path / "s.zarr") == []
    assert tree_digest(tmp_path / "s.zarr") == before
    g = zarr.open_group(str(tmp_path / "s.zarr"), mode="r+")
    g.attrs["depthkit"] = dict(g.attrs["depthkit"]) | {"version": VERSION + 1}
    with pytest.raises(StoreVersionError):
        migrate(tmp_path / "s.zarr")
