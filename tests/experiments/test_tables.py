"""The two table drivers in experiments/ at a tiny size: every stage runs, the tables print,
and running the same command again resumes instead of redoing the work."""

from __future__ import annotations

import csv
import importlib.util
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from depthkit.data import make_split
from depthkit.store import create_store, open_store
from depthkit.store.format import EPISODES
from depthkit.train import SeVAEConfig, train_sevae
from tests.data.conftest import add_sequence

ROOT = Path(__file__).resolve().parents[2]


def _run(script: str, *args: str) -> subprocess.CompletedProcess[str]:
    env = os.environ | {"DEPTHKIT_QUIET": "1", "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, str(ROOT / "experiments" / script), *args]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def sevae(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("vae") / "s.zarr"
    store = create_store(path, height=135, width=240)
    for i in range(2):
        add_sequence(store, f"seq{i}", 4, kind="sim", rods=True, seed=i)
    make_split(store, name="default", val=0.5, seed=0)
    out = path.parent / "run"
    return train_sevae(SeVAEConfig(store=str(path), out=str(out), epochs=1, batch=4, workers=0)).checkpoint


@pytest.mark.slow  # about 75 s: both VAEs trained through the driver, twice
def test_table1_trains_both_models_with_curves_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "t1"
    args = ["--out", str(out), "--worlds", "1", "--frames", "6", "--budget", "40", "--curve", "2", "--parallel"]
    first = _run("table1.py", *args)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    assert "| Semantic pixels |" in first.stdout and "thin labels on" in first.stdout
    assert "1 rendered clean, 1 with sensor noise" in first.stdout  # --clean-share 0.5 by default
    with open(out / "curve.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert sorted({r["model"] for r in rows}) == ["sevae", "vae"] and len(rows) == 4
    assert all(float(r["sim_entire_mse"]) > 0 for r in rows)
    assert (out / "curve_sim_thin_mse.png").is_file() and (out / "recon" / "recon.md").is_file()
    again = _run("table1.py", *args)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "epoch 1/" not in again.stdout  # nothing retrained


@pytest.mark.slow  # about 140 s: episodes, three networks and flights through the driver, twice
def test_table2_flies_three_methods_with_intervals_and_resumes(tmp_path: Path, sevae: Path) -> None:
    out = tmp_path / "t2"
    args = ["--vae", str(sevae), "--out", str(out), "--episodes", "3", "--presets", "dense", "--alternatives", "1"]
    args += ["--epochs", "1", "--runs", "1", "--tune-runs", "1", "--settings", "0.5:0,0.15:1", "--distance", "6"]
    args += ["--workers", "1"]
    first = _run("table2.py", *args)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    table = (out / "table.md").read_text()
    for method in ("seVAE-CPN", "end-to-end", "blind CPN"):
        assert f"| {method} |" in table
    for method in ("seVAE-CPN", "end-to-end"):  # tuned on their own; the blind CPN flies the first's
        assert f"{method}: flies threshold" in first.stdout
        assert len(list((out / "tune" / method.replace(" ", "_")).iterdir())) == 2
    assert not (out / "tune" / "blind_CPN").exists()
    assert "Wilson" in table and "chosen on seed 0" in table and "clean flight camera" in table
    blind = out / "blind-hold"  # a training stopped before its first epoch ended: only its config is there
    for f in blind.iterdir():
        if f.name != "config.json":
            f.unlink()
    again = _run("table2.py", *args)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "collected and built" in again.stdout and again.stdout.count("trained in") == 3
    assert (blind / "best.pt").is_file()  # trained again from the start
    assert (out / "table.md").read_text().count("chosen on seed") == 1


def test_table2_train_only_trains_the_three_networks_under_their_name(tmp_path: Path, sevae: Path) -> None:
    """The learning-rate sweep's step (``cpn_sweep.sh``): other collection worlds, run folders
    named for the lr, validation metrics printed, nothing flown."""
    out = tmp_path / "sweep"
    args = ["--vae", str(sevae), "--out", str(out), "--episodes", "2", "--presets", "dense", "--alternatives", "1"]
    args += ["--epochs", "1", "--workers", "1", "--collect-seed", "10", "--name=-lr1e-4", "--lr", "1e-4"]
    args += ["--train-only"]
    done = _run("table2.py", *args)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    for run in ("cpn-hold-lr1e-4", "e2e-hold-lr1e-4", "blind-hold-lr1e-4"):
        assert (out / run / "best.pt").is_file()
        assert '"lr": 0.0001' in (out / run / "config.json").read_text()
    assert done.stdout.count("validation BCE") == 3 and "trained only" in done.stdout
    assert not (out / "nav").exists() and not (out / "tune").exists() and not (out / "table.md").exists()
    store = open_store(out / "episodes.zarr")
    worlds = store.shard_ids(EPISODES)
    assert worlds and {store.shard(w, EPISODES).extra["config"]["collect"]["seed"] for w in worlds} == {10}


def _table1() -> Any:
    spec = importlib.util.spec_from_file_location("table1", ROOT / "experiments" / "table1.py")
    assert spec is not None and spec.loader is not None
    module = sys.modules.setdefault("table1", importlib.util.module_from_spec(spec))
    spec.loader.exec_module(module)  # registered first: its dataclasses look their module up
    return module


def test_labels_are_withheld_per_image_across_every_world(tmp_path: Path) -> None:
    """``--labeled-share`` keeps the labelled third on images of every world (the paper's
    per-image share), not on a third of the worlds: as asked, deterministic for a seed."""
    table1 = _table1()
    store = create_store(tmp_path / "s.zarr", height=36, width=48)
    for i in range(4):
        add_sequence(store, f"sim{i}", 6, kind="sim", rods=True, seed=i)
    add_sequence(store, "real", 6, kind="realsense", rods=False)
    split = make_split(store, name="t", val=0.2, seed=0)
    train = split.frames(store, "train")
    sim_train = [sid for sid, _ in train if store.shard(sid).kind == "sim"]
    total = sum(len(f) for _, f in train)

    def labelled() -> dict[str, set[int]]:
        out = {}
        for sid in sim_train:
            table = store.shard(sid).objects()
            out[sid] = {int(f) for f, t in zip(table["frame"], table["thin"], strict=True) if t}
        return out

    labeled, seen = table1.share_labels(store, train, 1 / 3, "image", 0)
    per_world = labelled()
    assert seen == total and labeled == math.ceil(total / 3) == sum(len(v) for v in per_world.values())
    assert len(sim_train) == 3 and all(per_world.values())  # every training world keeps some labels
    counts = [len(v) for v in per_world.values()]
    assert max(counts) - min(counts) <= 1  # evenly spread (every world has 6 thin frames)
    assert table1.share_labels(store, train, 1 / 3, "image", 0) == (labeled, total) and labelled() == per_world
    table1.share_labels(store, train, 1 / 3, "world", 0)  # the old rule: whole worlds
    by_world = labelled()
    assert any(not v for v in by_world.values()) and all(len(v) in (0, 6) for v in by_world.values())
    table1.share_labels(store, train, 1 / 3, "image", 0)  # labels restored from the objects' widths
    assert labelled() == per_world


def test_clean_share_sets_how_many_worlds_are_rendered_each_way() -> None:
    render_counts = _table1().render_counts
    assert render_counts(17, 0.5) == (17, 17)
    assert render_counts(17, 0.0) == (0, 17) and render_counts(17, 1.0) == (17, 0)
    assert render_counts(10, 0.25) == (3, 10) and render_counts(10, 0.75) == (10, 3)


def _render_pair(store: Any, world: str) -> None:
    """A world's clean and noisy renders: two shards of one sequence, as `ingest_sim` makes them."""
    import numpy as np

    from depthkit.geometry import Intrinsics
    from depthkit.store import ShardWriter, Source

    for noisy in (False, True):
        sid = f"{world}-{'noisy' if noisy else 'clean'}"
        source = Source("sim", f"sim://{sid}", f"{abs(hash(sid)) % 16**8:064x}")
        extra = {"config": {"sensor_noise": noisy}}
        with ShardWriter(
            store, sid, source=source, sequence=world, intrinsics=Intrinsics(50, 50, 24, 18), extra=extra
        ) as wr:
            for f in range(3):
                wr.append(np.full((36, 48), 1.0 + f, np.float32), timestamp_ns=f)
            wr.commit()


def test_a_fork_keeps_the_split_and_can_drop_the_clean_training_renders(tmp_path: Path) -> None:
    """``table1.py --fork-from``: the same worlds, split and validation frames; with
    ``--clean-share 0`` the training side keeps its noisy renders only."""
    from depthkit.data import load_split
    from depthkit.store import open_store

    table1 = _table1()
    store = create_store(tmp_path / "src" / "store.zarr", height=36, width=48)
    for i in range(6):
        _render_pair(store, f"w{i}")
    split = make_split(store, name=table1.SPLIT, val=0.34, seed=0)
    sides = {f"w{i}": split.side_of_sequence(f"w{i}") for i in range(6)}
    assert set(sides.values()) == {"train", "val"}
    table1.fork(tmp_path / "src", tmp_path / "both", 0.5)
    table1.fork(tmp_path / "src", tmp_path / "noisy", 0.0)
    both, noisy = open_store(tmp_path / "both" / "store.zarr"), open_store(tmp_path / "noisy" / "store.zarr")
    assert both.shard_ids() == store.shard_ids()
    want = sorted(f"{w}-{k}" for w, side in sides.items() for k in ("noisy", "clean") if k == "noisy" or side == "val")
    assert noisy.shard_ids() == want
    val = [(sid, f.tolist()) for sid, f in load_split(noisy, table1.SPLIT).frames(noisy, "val")]
    assert val == [(sid, f.tolist()) for sid, f in split.frames(store, "val")]
    assert open_store(tmp_path / "src" / "store.zarr").shard_ids() == store.shard_ids()  # the source is untouched
    (tmp_path / "both" / "store.zarr" / "marker").touch()
    table1.fork(tmp_path / "src", tmp_path / "both", 0.0)  # once made, a fork is left as it is
    assert (tmp_path / "both" / "store.zarr" / "marker").exists()
    assert not list(tmp_path.glob("*/store.zarr.partial"))


def test_table2_flies_the_table_again_with_a_noisy_flight_camera(tmp_path: Path) -> None:
    """``table2.py --sensor-noise``: the same methods, settings and courses, flown through the
    sim's sensor model into a table of their own beside the clean one."""
    import argparse

    from depthkit.navigation.evaluate import Method

    spec = importlib.util.spec_from_file_location("table2", ROOT / "experiments" / "table2.py")
    assert spec is not None and spec.loader is not None
    table2 = sys.modules.setdefault("table2", importlib.util.module_from_spec(spec))
    spec.loader.exec_module(table2)
    args = argparse.Namespace(runs=1, distance=1.0, speed=1.5, seed=1, workers=1, tune_seed=0, name="")
    oracle = Method("oracle", "oracle")
    noisy = table2.fly(args, [oracle], {"oracle": (0.5, 0)}, tmp_path, sensor_noise=True)
    assert "| oracle |" in noisy and "noisy flight camera" in noisy
    assert (tmp_path / "sensor-noise" / "table.md").read_text() == noisy
    assert not (tmp_path / "table.md").exists() and (tmp_path / "nav-sensor-noise" / "oracle" / "runs.jsonl").is_file()


def test_withheld_labels_leave_no_trace_and_come_back_as_rendered(tmp_path: Path) -> None:
    """`label_budget.py` withholds a frame's labels as a real frame has none (no ids, no rows),
    and a frame 'labelled by a person' gets exactly its rendered truth back."""
    import shutil

    import numpy as np

    from depthkit.store import open_store

    _table1()  # label_budget imports it by name, as when run from experiments/
    spec = importlib.util.spec_from_file_location("label_budget", ROOT / "experiments" / "label_budget.py")
    assert spec is not None and spec.loader is not None
    budget = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(budget)
    store = create_store(tmp_path / "s.zarr", height=36, width=48)
    add_sequence(store, "sim0", 6, kind="sim", rods=True)
    shutil.copytree(tmp_path / "s.zarr", tmp_path / "truth.zarr")
    truth = open_store(tmp_path / "truth.zarr")
    rendered = truth.shard("sim0").read(["instances"])["instances"]
    budget.withhold(store, "sim0", np.array([1, 3, 4]))
    shard = open_store(tmp_path / "s.zarr").shard("sim0")
    inst = shard.read(["instances"])["instances"]
    assert sorted(set(shard.objects()["frame"].tolist())) == [0, 2, 5]
    assert not inst[[1, 3, 4]].any() and np.array_equal(inst[[0, 2, 5]], rendered[[0, 2, 5]])
    assert budget.proposal_pixels(store, truth, {"sim0": np.array([1, 3, 4])})["pixel_recall"] == 0
    budget.restore(store, truth, "sim0", np.array([3]))
    shard = open_store(tmp_path / "s.zarr").shard("sim0")
    obj, want = shard.objects(), truth.shard("sim0").objects()
    rows = obj["frame"] == 3
    assert obj["instance"][rows].tolist() == want["instance"][want["frame"] == 3].tolist()
    assert obj["thin"][rows].tolist() == [True, False]  # the rod by its width, the box not
    inst = shard.read(["instances"])["instances"]
    assert np.array_equal(inst[3], rendered[3]) and not inst[[1, 4]].any()


def test_diagnose_intervals_are_paired_block_bootstraps() -> None:
    _table1()
    spec = importlib.util.spec_from_file_location("diagnose", ROOT / "experiments" / "diagnose.py")
    assert spec is not None and spec.loader is not None
    diagnose = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(diagnose)
    rng = __import__("numpy").random.default_rng(0)
    keys = [f"s{s}:{f}" for s in range(3) for f in range(40)]
    base = {k: [float(rng.uniform(1, 2)), 10, float(rng.uniform(5, 6)), 100] for k in keys}
    frames = {
        "FFT": {k: [2 * v[0], 10, v[2], 100] for k, v in base.items()},
        "vae": base,
        "same": dict(base),
    }
    md = diagnose.intervals(frames, "vae", resamples=200)
    rows = {line.split(" | ")[0].strip("| "): line.split(" | ")[1:] for line in md.splitlines()[2:]}
    assert rows["same"][2].startswith("1 (1-1)")  # paired: a copy of the reference is 1 on every draw
    assert rows["FFT"][2].startswith("2 (2-2)") and rows["vae"][4].startswith("0.5 (0.5-0.5)")
    point = sum(v[0] for v in base.values()) / (10 * len(base))
    assert rows["vae"][0].startswith(f"{point:.4g} (")
