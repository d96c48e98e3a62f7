"""`train sevae --cache`: frames held at the input size give the batches the loader gives."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import typer
from typer.testing import CliRunner

from cli.train import register
from depthkit.data import StoreDataset
from depthkit.errors import InputError
from depthkit.models.input import batch_to_input
from depthkit.train import train_sevae
from depthkit.train.cache import InputCache
from tests.train.conftest import tiny_config

SIZE = (45, 80)


def _app() -> typer.Typer:
    app = typer.Typer()
    register(app)
    return app


# 135x240 / 3: the footprint rule, not plain pooling of equal halves


def test_cached_frames_equal_the_loader_input(tiny_store: Path) -> None:
    ds = StoreDataset(tiny_store, "default", "train")
    cache = InputCache(ds, SIZE, read_batch=5)  # batches that cross stored blocks
    x, valid, weight = batch_to_input(ds.gather(np.arange(len(ds))), SIZE, torch.device("cpu"))
    assert torch.equal(cache.depth, x) and torch.equal(cache.valid, valid) and torch.equal(cache.weight, weight)
    assert bool((cache.weight > 1).any())  # the rods' weights survived the resampling


def test_an_epoch_visits_every_frame_once_in_a_seeded_order(tiny_store: Path) -> None:
    cache = InputCache(StoreDataset(tiny_store, "default", "train"), SIZE)
    first = torch.cat([b["index"] for b in cache.epoch(3, seed=0, epoch=0)])
    assert sorted(first.tolist()) == list(range(len(cache)))
    assert len(cache.epoch(3, seed=0, epoch=0)) == -(-len(cache) // 3)
    assert torch.equal(first, torch.cat([b["index"] for b in cache.epoch(3, seed=0, epoch=0)]))
    assert not torch.equal(first, torch.cat([b["index"] for b in cache.epoch(3, seed=0, epoch=1)]))
    shares = [torch.cat([b["index"] for b in cache.epoch(2, seed=0, epoch=0, rank=r, world=2)]) for r in (0, 1)]
    assert len(shares[0]) == len(shares[1]) and not set(shares[0].tolist()) & set(shares[1].tolist())


def test_flips_mirror_the_cached_frame_and_leave_the_cache(tiny_store: Path) -> None:
    cache = InputCache(StoreDataset(tiny_store, "default", "train"), SIZE)
    before = cache.depth.clone()
    batches = list(cache.epoch(len(cache), seed=0, epoch=0, flip=True))
    (b,) = batches
    m = b["flipped"]
    assert bool(m.any()) and not bool(m.all())
    assert torch.equal(b["depth"][m], before[b["index"][m]].flip(-1))
    assert torch.equal(b["depth"][~m], before[b["index"][~m]])
    assert torch.equal(cache.depth, before)


def test_refuses_more_than_the_free_memory(tiny_store: Path) -> None:
    with pytest.raises(InputError, match=r"--cache needs .* GB for 16 frames at 45x80"):
        InputCache(StoreDataset(tiny_store, "default", "train"), SIZE, memory_share=1e-12)


def test_training_with_the_cache_learns_and_resumes(tiny_store: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    first = train_sevae(tiny_config(tiny_store, out, epochs=3, cache=True, val_every=2, lr=1e-3))
    losses = [m["train_loss"] for m in first.metrics]
    assert all(np.isfinite(losses)) and losses[-1] < losses[0]
    # validated after epoch 2 and after the last, not after epoch 1
    assert [np.isfinite(m["val_loss"]) for m in first.metrics] == [False, True, True]
    assert json.loads((out / "config.json").read_text())["cache"] is True
    resumed = train_sevae(tiny_config(tiny_store, out, epochs=4, cache=False, resume=True))
    assert len(resumed.metrics) == 4


def test_cli_flag_reaches_the_config(tiny_store: Path, tmp_path: Path) -> None:
    out = tmp_path / "cli"
    r = CliRunner().invoke(
        _app(),
        [
            "train",
            "sevae",
            str(tiny_store),
            "--out",
            str(out),
            "--epochs",
            "1",
            "--batch",
            "8",
            "--workers",
            "0",
            "--cache",
            "--val-every",
            "3",
        ],
    )
    assert r.exit_code == 0, r.output
    saved = json.loads((out / "config.json").read_text())
    assert saved["cache"] is True and saved["val_every"] == 3


def test_cli_rejects_a_zero_validation_interval(tiny_store: Path, tmp_path: Path) -> None:
    r = CliRunner().invoke(
        _app(), ["train", "sevae", str(tiny_store), "--out", str(tmp_path / "z"), "--epochs", "1", "--val-every", "0"]
    )
    assert r.exit_code == 2 and "--val-every must be at least 1, got 0" in r.output
