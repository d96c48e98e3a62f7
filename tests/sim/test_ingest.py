"""``ingest_sim`` and ``depthkit ingest sim``: shards, labels, determinism and bad input."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from depthkit.ingest.errors import IngestError
from depthkit.ingest.sim import ingest_sim
from depthkit.sim.world import THIN_LIMIT_M, WorldConfig, generate_world
from depthkit.store import create_store, open_store
from depthkit.store.ids import config_sha256
from tests.conftest import tree_digest

SMALL: dict[str, Any] = {"section_length_m": 16.0, "section_width_m": 12.0}
ROOT = Path(__file__).resolve().parents[2]
runner = CliRunner()


def _ingest(path: Path, **kw: Any) -> list[str]:
    args: dict[str, Any] = {
        "preset": "dense",
        "worlds": 2,
        "frames_per_world": 5,
        "seed": 1,
        "world_overrides": SMALL,
    } | kw
    return ingest_sim(str(path), **args)


def _arrays(path: Path) -> dict[str, Any]:
    store = open_store(str(path))
    out: dict[str, Any] = {}
    for sid in store.shard_ids():
        sh = store.shard(sid)
        out[sid] = (sh.read(["depth", "valid", "instances", "timestamp_ns"]), sh.objects())
    return out


@pytest.fixture(scope="module")
def ingested(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sim") / "s.zarr"
    _ingest(path)
    return path


def test_one_shard_per_world_with_labels(ingested: Path) -> None:
    store = open_store(str(ingested))
    shards = [store.shard(s) for s in store.shard_ids()]
    assert sorted(s.sequence for s in shards) == ["dense-1-000", "dense-1-001"]
    thin_rows = 0
    for sh in shards:
        assert sh.kind == "sim" and sh.n_frames == 5
        assert sh.sha256 == config_sha256(sh.extra["config"])
        world = generate_world(WorldConfig.from_dict(sh.extra["config"]["world"]), name=sh.sequence)
        data = sh.read(["depth", "valid", "instances", "timestamp_ns"])
        depth = sh.depth_m()
        assert data["valid"].all()  # noiseless: nothing in range reads max range, valid
        assert np.all(np.diff(data["timestamp_ns"]) > 0)
        assert np.all(depth[data["instances"] == 0] == np.float32(store.meta.max_depth_m))
        obj = sh.objects()
        for f in range(sh.n_frames):
            ids, counts = np.unique(data["instances"][f], return_counts=True)
            table = {
                int(i): int(p) for i, p, fr in zip(obj["instance"], obj["pixels"], obj["frame"], strict=True) if fr == f
            }
            assert table == {int(i): int(c) for i, c in zip(ids, counts, strict=True) if i > 0}
        for inst, width, thin, label in zip(obj["instance"], obj["width_m"], obj["thin"], obj["label"], strict=True):
            o = world.object(int(inst))
            assert (o.label, bool(o.thin)) == (str(label), bool(thin))
            assert float(width) == pytest.approx(o.width_m, rel=1e-6)
            if thin:  # really thin: every solid of it is a tube under 5 cm across
                thin_rows += 1
                assert width < THIN_LIMIT_M
                assert all(2 * s.radius < THIN_LIMIT_M for s in o.shapes)  # type: ignore[attr-defined]
            else:
                assert width >= THIN_LIMIT_M
    assert thin_rows > 0 and sum(sh.labeled_frames() for sh in shards) > 0


def test_same_seed_same_arrays_and_rerun_skips(ingested: Path, tmp_path: Path) -> None:
    other = tmp_path / "again.zarr"
    ids = _ingest(other)
    a, b = _arrays(ingested), _arrays(other)
    assert sorted(a) == sorted(b) == sorted(ids)
    for sid in a:
        for name in a[sid][0]:
            assert np.array_equal(a[sid][0][name], b[sid][0][name]), name
        for col in a[sid][1]:
            assert np.array_equal(a[sid][1][col], b[sid][1][col]), col
    before = tree_digest(other)
    assert _ingest(other) == ids  # already there: nothing re-rendered
    assert tree_digest(other) == before
    different = _ingest(tmp_path / "seed2.zarr", seed=2, worlds=1)
    assert different[0] not in ids


def test_sensor_noise(tmp_path: Path) -> None:
    a = _ingest(tmp_path / "a.zarr", worlds=1, sensor_noise=True)
    b = _ingest(tmp_path / "b.zarr", worlds=1, sensor_noise=True)
    clean = _ingest(tmp_path / "c.zarr", worlds=1)
    assert a == b and a != clean
    sa = open_store(str(tmp_path / "a.zarr")).shard(a[0]).read(["depth", "valid", "instances"])
    sb = open_store(str(tmp_path / "b.zarr")).shard(b[0]).read(["depth", "valid", "instances"])
    sc = open_store(str(tmp_path / "c.zarr")).shard(clean[0]).read(["depth", "valid", "instances"])
    assert all(np.array_equal(sa[k], sb[k]) for k in sa)
    invalid = ~sa["valid"]
    assert 0.001 < invalid.mean() < 0.3
    assert np.all(sa["instances"][invalid] == 0) and np.all(sa["depth"][invalid] == 0)
    in_range = sc["valid"] & sa["valid"] & (sc["depth"] < 10000)
    assert np.any(sa["depth"][in_range] != sc["depth"][in_range])


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"preset": "crowded"}, "unknown preset"),
        ({"worlds": 0}, "--worlds"),
        ({"frames_per_world": 0}, "--frames-per-world"),
        ({"seed": -1}, "--seed"),
        ({"world_overrides": SMALL | {"radii": (4.0, 4.0, 80.0, 1.5)}}, "fits nothing"),
        ({"world_overrides": SMALL | {"section_width_m": 0.0}}, "section size"),
        ({"backend": "vulkan"}, "unknown render backend"),
    ],
)
def test_bad_input_leaves_the_store_as_it_was(tmp_path: Path, kw: dict[str, Any], match: str) -> None:
    missing = tmp_path / "none.zarr"
    with pytest.raises(IngestError, match=match):
        _ingest(missing, **kw)
    assert not missing.exists()
    existing = tmp_path / "s.zarr"
    create_store(str(existing))
    before = tree_digest(existing)
    with pytest.raises(IngestError, match=match):
        _ingest(existing, **kw)
    assert tree_digest(existing) == before


def test_cli_ingests_and_rejects_bad_input(tmp_path: Path) -> None:
    store = tmp_path / "cli.zarr"
    r = runner.invoke(app, ["ingest", "sim", str(store), "--preset", "sparse", "--frames-per-world", "2"])
    assert r.exit_code == 0, r.output
    assert open_store(str(store)).shard_ids()[0].startswith("sim-sparse-0-000-")
    before = tree_digest(store)
    for args in (["--preset", "crowded"], ["--worlds", "0"], ["--frames-per-world", "0"], ["--seed", "-3"]):
        r = runner.invoke(app, ["ingest", "sim", str(store), *args])
        assert r.exit_code == 2, (args, r.output)
        assert "Traceback" not in r.output
    assert tree_digest(store) == before


@pytest.mark.parametrize(
    "env, args, package",
    [
        ({"__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent/egl.json"}, [], "libegl-mesa0"),
        ({}, ["--backend", "osmesa"], "libosmesa6"),
    ],
)
def test_no_opengl_names_the_system_package(tmp_path: Path, env: dict[str, str], args: list[str], package: str) -> None:
    store = tmp_path / "gl.zarr"
    child_env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"} | env | {"DEPTHKIT_QUIET": "1"}
    if args and _osmesa_present():
        pytest.skip("OSMesa is installed here")
    r = subprocess.run(
        [sys.executable, "-m", "cli.main", "ingest", "sim", str(store), "--frames-per-world", "1", *args],
        cwd=ROOT,
        env=child_env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "apt-get install" in lines[0] and package in lines[0]
    assert not store.exists()


def _osmesa_present() -> bool:
    import ctypes.util

    return ctypes.util.find_library("OSMesa") is not None
