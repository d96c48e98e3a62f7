"""Batch commands on Dask (``--workers N``, ``--scheduler``): the same bytes as on one process,
and a failing unit that costs only itself.

One LocalCluster of two worker processes serves the module through ``--scheduler``; one run
starts its own with ``--workers 2``.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cli.main import app
from depthkit.cluster import local_cluster, run_tasks
from depthkit.ingest.sim import SimWorld, ingest_sim, ingest_world, sim_worlds
from depthkit.models.checkpoint import save_checkpoint
from depthkit.models.latents import read_latents
from depthkit.models.sevae import SeVAE, SeVAEModelConfig
from depthkit.samples.nyu import write_demo_mat
from depthkit.samples.ros import write_recording
from depthkit.store import open_store
from tests.ingest.ros.helpers import K, as_units, depth_metres
from tests.label.helpers import synthetic_store

runner = CliRunner()


@pytest.fixture(autouse=True)
def quiet(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DEPTHKIT_QUIET", "1")


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    with local_cluster(2) as cluster:
        yield str(cluster.scheduler_address)


def shard_bytes(store: Path, root: str = "shards") -> dict[str, bytes]:
    """Every array chunk of every shard under `root`, by path: metadata (times) left out."""
    base = store / root
    return {
        str(p.relative_to(base)): p.read_bytes()
        for p in sorted(base.rglob("*"))
        if p.is_file() and p.name != "zarr.json"
    }


def ok(args: list[str]) -> str:
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    return r.output


SMALL = {"section_length_m": 16.0, "section_width_m": 12.0}  # as tests/sim: quick worlds


def _sim_tasks(path: Path) -> list[SimWorld]:
    return sim_worlds(str(path), "dense", worlds=2, frames_per_world=2, seed=4, world_overrides=SMALL)


def test_ingest_sim_same_bytes_on_one_and_two_workers(tmp_path: Path) -> None:
    here, one, two = (tmp_path / f"{n}.zarr" for n in ("here", "one", "two"))
    ids = ingest_sim(str(here), "dense", 2, 2, seed=4, world_overrides=SMALL)
    reference = shard_bytes(here)
    assert len({k.split("/")[0] for k in reference}) == 2
    for path, n in ((one, 1), (two, 2)):
        outcomes = run_tasks(ingest_world, _sim_tasks(path), workers=n, progress=False)
        assert [o.summary for o in outcomes] == [{"shard": i, "frames": 2, "skipped": False} for i in ids]
        assert shard_bytes(path) == reference and open_store(path).shard_ids() == ids


def test_ingest_sim_command_on_the_cluster(tmp_path: Path, scheduler: str) -> None:
    args = ["--preset", "sparse", "--worlds", "2", "--frames-per-world", "2", "--seed", "4"]
    out = ok(["ingest", "sim", str(tmp_path / "s.zarr"), *args, "--workers", "2"])  # a cluster of its own
    assert "sparse-4-001  2 frames -> sim-sparse-4-001-" in out and "2 shard(s) in" in out
    before = shard_bytes(tmp_path / "s.zarr")
    again = ok(["ingest", "sim", str(tmp_path / "s.zarr"), *args, "--scheduler", scheduler])
    assert again.count("(already in the store)") == 2 and shard_bytes(tmp_path / "s.zarr") == before


def test_episodes_collect_same_bytes_on_the_cluster(tmp_path: Path, scheduler: str) -> None:
    args = ["--preset", "sparse", "--episodes", "3", "--per-world", "2", "--timeout", "1.5", "--seed", "2"]
    ok(["episodes", "collect", str(tmp_path / "a.zarr"), *args])
    out = ok(["episodes", "collect", str(tmp_path / "b.zarr"), *args, "--scheduler", scheduler])
    assert "world 1" in out and "1 episodes" in out
    a, b = shard_bytes(tmp_path / "a.zarr", "episodes"), shard_bytes(tmp_path / "b.zarr", "episodes")
    assert a and a == b


def test_episodes_collect_with_the_planner_on_the_cluster(tmp_path: Path, scheduler: str) -> None:
    """Each task builds its own planner from the run's settings: the same episodes as here."""
    args = ["--preset", "sparse", "--episodes", "2", "--per-world", "1", "--timeout", "1.0", "--seed", "3"]
    args += ["--planner", "oracle", "--explore", "0.5"]
    ok(["episodes", "collect", str(tmp_path / "a.zarr"), *args])
    ok(["episodes", "collect", str(tmp_path / "b.zarr"), *args, "--scheduler", scheduler])
    a, b = shard_bytes(tmp_path / "a.zarr", "episodes"), shard_bytes(tmp_path / "b.zarr", "episodes")
    assert a and a == b


def test_label_auto_same_bytes_on_the_cluster(tmp_path: Path, scheduler: str) -> None:
    first = synthetic_store(tmp_path / "a.zarr", "rec0", n=3, kind="realsense", labels=True)
    synthetic_store(tmp_path / "a.zarr", "rec1", n=2, kind="realsense", seed=1, store=first)
    shutil.copytree(tmp_path / "a.zarr", tmp_path / "b.zarr")
    args = ["--max-width-m", "0.04", "--propose"]
    here = ok(["label", "auto", str(tmp_path / "a.zarr"), *args])
    there = ok(["label", "auto", str(tmp_path / "b.zarr"), *args, "--scheduler", scheduler])
    assert here.splitlines()[-2:] == [
        line.replace(str(tmp_path / "b.zarr"), str(tmp_path / "a.zarr")) for line in there.splitlines()[-2:]
    ]
    assert shard_bytes(tmp_path / "a.zarr") == shard_bytes(tmp_path / "b.zarr")


def test_a_corrupt_recording_fails_alone(tmp_path: Path, scheduler: str) -> None:
    a = write_recording(tmp_path / "a.bag", as_units(depth_metres(2, seed=1), 0.001), intrinsics=K)
    b = write_recording(tmp_path / "b.bag", as_units(depth_metres(2, seed=2), 0.001), intrinsics=K)
    b.write_bytes(b.read_bytes()[:3000])  # cut short
    c = write_recording(tmp_path / "c.bag", as_units(depth_metres(3, seed=3), 0.001), intrinsics=K)
    store = tmp_path / "s.zarr"
    r = runner.invoke(app, ["ingest", "realsense", str(store), str(a), str(b), str(c), "--scheduler", scheduler])
    assert r.exit_code == 2 and "Traceback" not in r.output
    rows = {line.split()[0]: line for line in r.output.splitlines() if line.startswith(str(tmp_path))}
    assert rows[str(a)].split()[1] == "2" and rows[str(c)].split()[1] == "3"
    assert "FAILED: unreadable or corrupt recording" in rows[str(b)]
    assert "1 of 3 recording(s) failed (b.bag)" in r.output
    s = open_store(store)
    assert sorted(s.shard(i).sequence for i in s.shard_ids()) == ["a", "c"]
    staging = store / ".staging"
    assert not staging.exists() or not any(staging.iterdir())


def test_workers_and_scheduler_exclude_each_other(tmp_path: Path) -> None:
    r = runner.invoke(app, ["ingest", "sim", str(tmp_path / "s.zarr"), "--workers", "2", "--scheduler", "tcp://x:1"])
    assert r.exit_code == 2 and "not both" in r.output and not (tmp_path / "s.zarr").exists()


def test_ingest_nyu_scenes_on_the_cluster(tmp_path: Path, scheduler: str) -> None:
    mat = write_demo_mat(tmp_path / "nyu_depth_v2_labeled.mat", n_frames=5)  # two scenes
    ok(["ingest", "nyu", str(tmp_path / "a.zarr"), str(mat)])
    out = ok(["ingest", "nyu", str(tmp_path / "b.zarr"), str(mat), "--scheduler", scheduler])
    assert "2 scene(s); wrote 2 shard(s), 5 frames" in out
    assert shard_bytes(tmp_path / "a.zarr") == shard_bytes(tmp_path / "b.zarr")


def test_encode_shards_on_the_cluster(tmp_path: Path, scheduler: str) -> None:
    torch.manual_seed(0)
    state = {"model_config": SeVAEModelConfig(size="135x240").to_dict(), "model": SeVAE(135, 240).state_dict()}
    ckpt = save_checkpoint(tmp_path / "enc.pt", state)
    first = synthetic_store(tmp_path / "a.zarr", "rec0", n=3)
    synthetic_store(tmp_path / "a.zarr", "rec1", n=2, seed=1, store=first)
    shutil.copytree(tmp_path / "a.zarr", tmp_path / "b.zarr")
    ok(["encode", str(tmp_path / "a.zarr"), "--checkpoint", str(ckpt), "--precision", "fp32"])
    out = ok(
        ["encode", str(tmp_path / "b.zarr"), "--checkpoint", str(ckpt), "--precision", "fp32", "--scheduler", scheduler]
    )
    assert [line.split()[1:] for line in out.splitlines()[1:]] == [["3", "latents"], ["2", "latents"]]
    for sid in ("rec0", "rec1"):
        here, there = (read_latents(tmp_path / f"{n}.zarr", sid) for n in "ab")
        assert here.shape == there.shape and np.allclose(here, there, atol=1e-5)  # thread counts differ
