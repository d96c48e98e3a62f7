"""The two table drivers in experiments/ at a tiny size: every stage runs, the tables print,
and running the same command again resumes instead of redoing the work."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

from depthkit.data import make_split
from depthkit.store import create_store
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


def test_table1_trains_both_models_with_curves_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "t1"
    args = ["--out", str(out), "--worlds", "1", "--frames", "6", "--budget", "20", "--curve", "2", "--parallel"]
    first = _run("table1.py", *args)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    assert "| Semantic pixels |" in first.stdout and "thin labels on" in first.stdout
    with open(out / "curve.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert sorted({r["model"] for r in rows}) == ["sevae", "vae"] and len(rows) == 4
    assert all(float(r["sim_entire_mse"]) > 0 for r in rows)
    assert (out / "curve_sim_thin_mse.png").is_file() and (out / "recon" / "recon.md").is_file()
    again = _run("table1.py", *args)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "epoch 1/" not in again.stdout  # nothing retrained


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
    assert "Wilson" in table and "chosen on seed 0" in table
    blind = out / "blind-hold"  # a training stopped before its first epoch ended: only its config is there
    for f in blind.iterdir():
        if f.name != "config.json":
            f.unlink()
    again = _run("table2.py", *args)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "collected and built" in again.stdout and again.stdout.count("trained in") == 3
    assert (blind / "best.pt").is_file()  # trained again from the start
    assert (out / "table.md").read_text().count("chosen on seed") == 1
