"""Training in two processes under torchrun (gloo on the CPU) against one process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from depthkit.episodes.build import build_datapoints
from depthkit.models.checkpoint import load_checkpoint
from depthkit.store import create_store
from depthkit.train.cpn import CPNTrainConfig, train_cpn
from depthkit.train.distributed import Ranks, torchrun_argv
from tests.episodes.helpers import write_episodes
from tests.train.conftest import tiny_config

ROOT = Path(__file__).resolve().parents[2]

# The seVAE's reparameterisation noise is drawn per rank (seeded by seed, epoch and rank), so
# two ranks and one process see different noise on the same frames; everything else (the init,
# the frames of each step, the gradient mean) is the same. On the tiny store at lr 1e-3 the
# two steps lower the loss by about 1% (train) and 1.2% (val), and the noise moves the result
# by about 1e-4 relative: 1e-3 leaves room for other CPUs' rounding and still fails for a
# step on other frames or with another gradient (a batch of 8 instead of 16 moves it by 1e-2).
SEVAE_RTOL = 1e-3
# After the first step the paper's 11.6 M-parameter network (the 135x240 grids) diverges more:
# Adam moves each weight by about lr whatever its gradient, so the per-rank noise flips the
# sign of many near-zero gradients in the 8.8 M-weight dense layer, and the losses after a step
# agree to about 1 % only. The first train loss (the initial weights, the step's frames) still
# holds to SEVAE_RTOL, which is what tells the frames of a step apart.
SEVAE_STEP_RTOL = 3e-2
# The CPN has no noise and each step's datapoints are the same, so only rounding differs (the
# gradient summed in another order). Adam moves a weight by about lr in its first steps
# whatever the size of its gradient, so weights whose gradient is near zero can differ by
# that much (the weights are not compared); after one epoch of 7 steps the losses agree to
# about 1e-5 relative, while a batch of 8 instead of 7 moves the validation loss by 6e-3.
CPN_RTOL = 1e-4


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "DEPTHKIT_QUIET": "1", "OMP_NUM_THREADS": "1"}


def _run(args: list[str]) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(args, env=_env(), capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc


def _depthkit(*args: str) -> subprocess.CompletedProcess[str]:
    return _run([sys.executable, "-m", "depthkit", *args])


def test_torchrun_command_drops_nproc() -> None:
    argv = torchrun_argv(3, ["train", "sevae", "s.zarr", "--nproc", "3", "--out", "r", "--nproc=3"])
    assert argv[1:7] == ["-m", "torch.distributed.run", "--standalone", "--nproc-per-node=3", "-m", "depthkit"]
    assert argv[7:] == ["train", "sevae", "s.zarr", "--out", "r"]


def test_shares_of_a_batch_weight_to_its_mean() -> None:
    rows = np.arange(7)
    parts = [Ranks(rank=r, world=3, local_rank=r, device=torch.device("cpu")).share(rows) for r in range(3)]
    assert [p.tolist() for p, _ in parts] == [[0, 1, 2], [3, 4], [5, 6]]
    assert sum(w for _, w in parts) == pytest.approx(3.0)  # DDP divides by 3: the mean over 7 rows
    lone = Ranks(rank=1, world=2, local_rank=1, device=torch.device("cpu")).share(np.arange(1))
    assert lone[1] == 0.0 and len(lone[0]) == 1  # no rows: one at weight 0, to join the reduction


@pytest.mark.slow  # about 60 s: three torchrun launches of the 11.6 M-parameter network
def test_sevae_nproc_2_matches_one_process_and_resumes(tiny_store: Path, tmp_path: Path) -> None:
    """``--batch 16`` is the whole train side (two sequences, one block each, one per rank):
    each step sees the same frames in one process and in two."""
    common = [
        "train",
        "sevae",
        str(tiny_store),
        "--batch",
        "16",
        "--workers",
        "0",
        "--precision",
        "fp32",
        "--lr",
        "1e-3",
    ]
    straight = tmp_path / "straight"
    proc = _depthkit(*common, "--out", str(straight), "--epochs", "2", "--nproc", "2")
    assert proc.stdout.count("training seVAE") == 1 and proc.stdout.count("checkpoint:") == 1  # rank 0 speaks
    assert "2 process(es) (8 of each batch of 16 frames per process)" in proc.stdout
    # only rank 0 writes: one set of files, and nothing a second rank would leave
    assert sorted(p.name for p in straight.iterdir()) == [
        "config.json",
        "last.pt",
        "loss.png",
        "metrics.csv",
        "recon_epoch001.png",
        "recon_epoch002.png",
    ]
    assert json.loads((straight / "config.json").read_text())["batch"] == 16

    resumed = tmp_path / "resumed"
    _depthkit(*common, "--out", str(resumed), "--epochs", "1", "--nproc", "2")
    proc = _depthkit(
        "train", "sevae", str(tiny_store), "--out", str(resumed), "--epochs", "2", "--resume", "--nproc", "2"
    )
    assert "resuming" in proc.stdout
    a, b = load_checkpoint(straight / "last.pt"), load_checkpoint(resumed / "last.pt")
    assert b["epoch"] == 2 and all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert [m["train_loss"] for m in a["metrics"]] == [m["train_loss"] for m in b["metrics"]]

    from depthkit.train import train_sevae

    one = train_sevae(tiny_config(tiny_store, tmp_path / "one", epochs=2, batch=16, lr=1e-3, precision="fp32"))
    assert round(a["metrics"][0]["frames_per_s"] * a["metrics"][0]["seconds"]) == 16  # both ranks' frames
    assert a["metrics"][0]["train_loss"] == pytest.approx(one.metrics[0]["train_loss"], rel=SEVAE_RTOL)
    for two_row, one_row in zip(a["metrics"], one.metrics, strict=True):
        for key in ("train_loss", "val_loss"):
            assert two_row[key] == pytest.approx(one_row[key], rel=SEVAE_STEP_RTOL), key


@pytest.fixture(scope="module")
def episode_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("episodes") / "ep.zarr"
    store = create_store(path, height=16, width=16)
    rng = np.random.default_rng(0)
    for world in range(2):
        write_episodes(store, world, [12, 13, 14], horizon=5, rng=rng)
    build_datapoints(store)
    return path


def test_cpn_nproc_2_matches_one_process(episode_store: Path, tmp_path: Path) -> None:
    """Two ranks with a share of each batch of 7 (uneven shares) follow one process."""
    args = ["--datapoints", "default", "--blind", "--epochs", "1", "--batch", "7", "--lr", "1e-3"]
    two = tmp_path / "two"
    proc = _depthkit("train", "cpn", str(episode_store), "--out", str(two), *args, "--nproc", "2")
    assert proc.stdout.count("checkpoints:") == 1
    assert sorted(p.name for p in two.iterdir()) == [
        "best.pt",
        "config.json",
        "last.pt",
        "loss.png",
        "metrics.csv",
        "val_steps.json",
        "val_steps.png",
    ]
    one = train_cpn(
        CPNTrainConfig(
            store=str(episode_store),
            datapoints="default",
            vae=None,
            out=str(tmp_path / "one"),
            blind=True,
            epochs=1,
            batch=7,
            lr=1e-3,
        )
    )
    a, b = load_checkpoint(two / "last.pt", kind="cpn"), load_checkpoint(one / "last.pt", kind="cpn")
    for ra, rb in zip(a["metrics"], b["metrics"], strict=True):
        for key in ("train_bce", "val_bce"):
            assert ra[key] == pytest.approx(rb[key], rel=CPN_RTOL), key
