from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from typer.testing import CliRunner

from cli.main import app
from depthkit.episodes.build import build_datapoints
from depthkit.episodes.collect import CollectConfig, collect_episodes
from depthkit.models.checkpoint import load_checkpoint
from depthkit.models.latents import EPISODE_LATENT_ARRAYS
from depthkit.models.load import load_cpn
from depthkit.store import create_store, open_store
from depthkit.store import format as fmt
from depthkit.train import TrainResult
from depthkit.train.cpn import CPNTrainConfig, roc_auc, step_metrics, train_cpn
from depthkit.train.curves import CHART_SIZE


@pytest.fixture(scope="module")
def episode_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("episodes") / "ep.zarr"
    store = create_store(path, height=135, width=240)
    collect_episodes(store, CollectConfig(preset="dense", episodes=6, episodes_per_world=3, timeout_s=6.0, seed=2))
    build_datapoints(store, flip=True)
    return path


def test_roc_auc_and_step_metrics_by_hand() -> None:
    scores = np.array([0.1, 0.4, 0.35, 0.8])
    labels = np.array([0, 0, 1, 1])
    assert roc_auc(scores, labels) == pytest.approx(0.75)  # 3 of 4 (pos, neg) pairs ordered right
    assert roc_auc(np.array([0.5, 0.5]), np.array([0, 1])) == pytest.approx(0.5)
    assert math.isnan(roc_auc(scores, np.ones(4)))
    m = step_metrics(np.array([[0.9], [0.2], [0.7]]), np.array([[1.0], [0.0], [0.0]]))
    assert m["precision"][0] == pytest.approx(0.5) and m["recall"][0] == pytest.approx(1.0)
    assert m["f1"][0] == pytest.approx(2 / 3)


def test_cpn_on_latents_trains_stores_latents_and_resumes(
    episode_store: Path, trained: TrainResult, tmp_path: Path
) -> None:
    store_path = tmp_path / "ep.zarr"
    shutil.copytree(episode_store, store_path)
    base = {"store": str(store_path), "datapoints": "default", "vae": str(trained.checkpoint), "batch": 16, "lr": 1e-3}
    straight = train_cpn(CPNTrainConfig(out=str(tmp_path / "a"), epochs=2, **base))  # type: ignore[arg-type]
    for name in ("config.json", "metrics.csv", "loss.png", "last.pt", "best.pt"):
        assert (straight / name).is_file(), name
    with Image.open(straight / "val_steps.png") as im:  # BCE, precision, recall, F1, ROC-AUC per step
        assert im.size == (CHART_SIZE[1], CHART_SIZE[0])
        assert im.text["Title"] == "CPN validation metrics per horizon step, epoch 2"
    store = open_store(store_path)
    for sid in store.shard_ids(fmt.EPISODES):
        shard = store.shard(sid, fmt.EPISODES)
        for name in EPISODE_LATENT_ARRAYS:
            assert shard.array(name).shape == (shard.n_frames, 128)
    half = train_cpn(CPNTrainConfig(out=str(tmp_path / "b"), epochs=1, **base))  # type: ignore[arg-type]
    resumed = train_cpn(CPNTrainConfig(out=str(half), epochs=2, resume=True, **base))  # type: ignore[arg-type]
    a = load_checkpoint(straight / "last.pt", kind="cpn")["model"]
    b = load_checkpoint(resumed / "last.pt", kind="cpn")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    model, state = load_cpn(straight / "best.pt")
    assert state["epoch"] >= 1 and not state["end_to_end"]
    assert state["latent_precision"] == "fp32"  # the episode latents' own, which flights encode at
    out = model(torch.zeros(3, 128), torch.zeros(3, 6), torch.zeros(3, 15, 4))
    assert out.shape == (3, 15)


def test_end_to_end_baseline_trains_on_images(episode_store: Path, tmp_path: Path) -> None:
    run = train_cpn(
        CPNTrainConfig(
            store=str(episode_store),
            datapoints="default",
            vae=None,
            out=str(tmp_path / "e"),
            epochs=1,
            batch=16,
            end_to_end=True,
            size="135x240",
        )
    )
    model, state = load_cpn(run / "last.pt")
    assert state["end_to_end"] and state["input_size"] == [135, 240]
    assert model(torch.zeros(2, 1, 135, 240), torch.zeros(2, 6), torch.zeros(2, 15, 4)).shape == (2, 15)


def test_blind_ablation_trains_on_state_and_actions_only(episode_store: Path, tmp_path: Path) -> None:
    from depthkit.navigation.evaluate import Method, learned_scorer_factory

    before = sorted(p.relative_to(episode_store) for p in episode_store.rglob("*"))
    run = train_cpn(
        CPNTrainConfig(
            store=str(episode_store),
            datapoints="default",
            vae=None,
            out=str(tmp_path / "b"),
            epochs=1,
            batch=16,
            blind=True,
        )
    )
    assert sorted(p.relative_to(episode_store) for p in episode_store.rglob("*")) == before  # no latents written
    _, state = load_cpn(run / "last.pt")
    assert state["blind"] and not state["end_to_end"]
    make = learned_scorer_factory(Method("blind", str(run / "last.pt")), 10.0, False, 100.0)
    pose = lambda: (np.zeros(6, np.float32), 0.0)  # noqa: E731
    near, far = np.full((135, 240), 0.5, np.float32), np.full((135, 240), 9.0, np.float32)
    states = np.random.default_rng(0).normal(size=(3, 6)).astype(np.float32)
    seqs = np.random.default_rng(1).normal(size=(4, 15, 4)).astype(np.float32)
    # the image never reaches a blind CPN: the same scores whatever it sees
    scores = make(pose, near)(states, seqs)
    assert scores.shape == (3, 4, 15)
    np.testing.assert_array_equal(scores, make(pose, far)(states, seqs))
    with pytest.raises(Exception, match="--blind"):
        train_cpn(
            CPNTrainConfig(
                store=str(episode_store),
                datapoints="default",
                vae=None,
                out=str(tmp_path / "c"),
                epochs=1,
                blind=True,
                end_to_end=True,
            )
        )


def test_cli_needs_vae_or_end_to_end(episode_store: Path, tmp_path: Path) -> None:
    r = CliRunner().invoke(app, ["train", "cpn", str(episode_store), "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "--vae" in r.output


def test_export_model_writes_the_cpn_as_onnx(episode_store: Path, trained: TrainResult, tmp_path: Path) -> None:
    from depthkit.models.export import run_onnx

    store_path = tmp_path / "ep.zarr"
    shutil.copytree(episode_store, store_path)
    run = train_cpn(
        CPNTrainConfig(
            store=str(store_path),
            datapoints="default",
            vae=str(trained.checkpoint),
            out=str(tmp_path / "c"),
            epochs=1,
            batch=16,
        )
    )
    r = CliRunner().invoke(app, ["export-model", str(run / "last.pt"), str(tmp_path / "cpn.onnx")])
    assert r.exit_code == 0, r.output
    model, _ = load_cpn(run / "last.pt")
    x = {
        "latent": np.random.default_rng(0).normal(size=(2, 128)).astype(np.float32),
        "state": np.zeros((2, 6), np.float32),
        "actions": np.ones((2, 7, 4), np.float32),
    }
    got = run_onnx(tmp_path / "cpn.onnx", x)
    with torch.no_grad():
        ref = torch.sigmoid(model(*(torch.from_numpy(v) for v in x.values()))).numpy()
    np.testing.assert_allclose(got, ref, atol=1e-5)


@pytest.mark.parametrize("end_to_end", [False, True])
def test_bf16_cpn_training_keeps_checkpoints_fp32(episode_store: Path, tmp_path: Path, end_to_end: bool) -> None:
    run = train_cpn(
        CPNTrainConfig(
            store=str(episode_store),
            datapoints="default",
            vae=None,
            out=str(tmp_path / "p"),
            epochs=1,
            batch=16,
            blind=not end_to_end,
            end_to_end=end_to_end,
            size="135x240" if end_to_end else None,
            precision="bf16",
        )
    )
    state = load_checkpoint(run / "last.pt", kind="cpn")
    assert state["config"]["precision"] == "bf16"
    assert all(t.dtype == torch.float32 for t in state["model"].values() if t.is_floating_point())
    assert math.isfinite(state["metrics"][-1]["train_bce"])
