from __future__ import annotations

import csv
import hashlib
import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import pytest
import torch

from depthkit.errors import DepthkitError, InputError
from depthkit.models.checkpoint import load_checkpoint
from depthkit.models.load import load_model
from depthkit.store.schema import validate
from depthkit.train import SeVAEConfig, TrainingError, TrainResult, train_sevae
from depthkit.train.distributed import Ranks
from tests.train.conftest import tiny_config


def test_run_directory_is_complete(trained: TrainResult) -> None:
    run = trained.run
    names = {p.name for p in run.iterdir()}
    assert {"config.json", "metrics.csv", "loss.png", "recon_epoch001.png", "recon_epoch002.png", "last.pt"} <= names
    cfg = json.loads((run / "config.json").read_text())
    validate(cfg, "sevae-config.schema.json", None, "config.json")
    assert cfg["size"] == "135x240" and cfg["vanilla"] is False and cfg["epochs"] == 2
    rows = list(csv.DictReader((run / "metrics.csv").read_text().splitlines()))
    assert [float(r["epoch"]) for r in rows] == [1.0, 2.0]
    assert all(float(r["train_loss"]) > 0 and float(r["val_loss"]) > 0 for r in rows)
    assert float(rows[1]["train_loss"]) < float(rows[0]["train_loss"])
    assert cv2.imread(str(run / "loss.png")) is not None
    montage = cv2.imread(str(run / "recon_epoch002.png"))
    assert montage is not None and montage.shape[1] > 3 * 240  # input / reconstruction / weights


def test_checkpoint_loads_with_weights_only(trained: TrainResult) -> None:
    state = torch.load(trained.checkpoint, weights_only=True)
    assert state["epoch"] == 2 and state["optimizer"]["state"] and len(state["metrics"]) == 2
    model, config = load_model(trained.checkpoint)
    assert config.size == "135x240" and not model.training
    for k, v in model.state_dict().items():
        assert torch.equal(v, state["model"][k])
    assert model.encode(torch.rand(1, 1, 135, 240)).shape == (1, 128)


def test_resume_continues_bit_for_bit(tiny_store: Path, trained: TrainResult, tmp_path: Path) -> None:
    train_sevae(tiny_config(tiny_store, tmp_path / "b", epochs=1))
    resumed = train_sevae(tiny_config(tiny_store, tmp_path / "b", epochs=2, resume=True))
    a = load_checkpoint(trained.checkpoint)
    b = load_checkpoint(resumed.checkpoint)
    assert a["epoch"] == b["epoch"] == 2
    assert a["model"].keys() == b["model"].keys()
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    for k, sa in a["optimizer"]["state"].items():
        for name, t in sa.items():
            assert torch.equal(t, b["optimizer"]["state"][k][name]), (k, name)
    for ma, mb in zip(trained.metrics, resumed.metrics, strict=True):
        assert ma["train_loss"] == mb["train_loss"] and ma["val_loss"] == mb["val_loss"]
    assert len(list(csv.DictReader((tmp_path / "b" / "metrics.csv").read_text().splitlines()))) == 2


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(
    tiny_store: Path, trained: TrainResult, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    shutil.copytree(trained.run, run)
    last = run / "last.pt"
    before = hashlib.sha256(last.read_bytes()).hexdigest()
    expected = r"loss became (nan|inf).*last good checkpoint .*last\.pt \(after epoch 2\)"
    with pytest.raises(TrainingError, match=expected):
        train_sevae(tiny_config(tiny_store, run, epochs=4, lr=1e30, resume=True))
    assert hashlib.sha256(last.read_bytes()).hexdigest() == before
    assert len(list(csv.DictReader((run / "metrics.csv").read_text().splitlines()))) == 2
    assert issubclass(TrainingError, InputError)


def test_existing_run_needs_resume_and_a_matching_config(
    tiny_store: Path, trained: TrainResult, tmp_path: Path
) -> None:
    with pytest.raises(InputError, match="--resume"):
        train_sevae(tiny_config(tiny_store, trained.run))
    with pytest.raises(InputError, match="beta"):
        train_sevae(tiny_config(tiny_store, trained.run, beta=2.0, epochs=3, resume=True))
    with pytest.raises(InputError, match="nothing to resume"):
        train_sevae(tiny_config(tiny_store, tmp_path / "other", resume=True))


def test_invalid_config_is_rejected(tiny_store: Path, tmp_path: Path) -> None:
    with pytest.raises(DepthkitError, match="batch"):
        train_sevae(tiny_config(tiny_store, tmp_path / "run", batch=0))
    with pytest.raises(InputError, match="larger"):
        train_sevae(tiny_config(tiny_store, tmp_path / "run", size="270x480"))
    with pytest.raises(DepthkitError, match="size"):
        train_sevae(replace(tiny_config(tiny_store, tmp_path / "run"), size="20x20"))
    assert not (tmp_path / "run" / "last.pt").exists()


def test_downsized_training_from_a_larger_store(tmp_path: Path) -> None:
    from depthkit.data import make_split
    from depthkit.store import create_store
    from tests.data.conftest import add_sequence

    store = create_store(tmp_path / "big.zarr", height=270, width=480)
    add_sequence(store, "a", 4, kind="sim")
    add_sequence(store, "b", 4, kind="realsense")
    make_split(store, name="default", val=0.5, seed=0)
    res = train_sevae(tiny_config(Path(store.path), tmp_path / "run", size="135x240", batch=4))
    model, cfg = load_model(res.checkpoint)
    assert model.size == (135, 240) and cfg.size == "135x240"
    assert Path(res.run, "recon_epoch001.png").is_file()


def test_resume_is_exact_with_loader_workers(tiny_store: Path, tmp_path: Path) -> None:
    straight = train_sevae(tiny_config(tiny_store, tmp_path / "a", epochs=2, workers=1))
    train_sevae(tiny_config(tiny_store, tmp_path / "b", epochs=1, workers=1))
    resumed = train_sevae(tiny_config(tiny_store, tmp_path / "b", epochs=2, workers=1, resume=True))
    a = load_checkpoint(straight.checkpoint)["model"]
    b = load_checkpoint(resumed.checkpoint)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert straight.metrics[1]["train_loss"] == resumed.metrics[1]["train_loss"]


def test_batch_weights_and_a_cosine_schedule_are_recorded_and_followed(tiny_store: Path, tmp_path: Path) -> None:
    """``--weights batch`` (the authors' code's pooling) trains and is kept in config.json; the
    rate warms up, then falls along the cosine (metrics keep the last step's)."""
    from depthkit.train.schedule import lr_at

    cfg = tiny_config(tiny_store, tmp_path / "run", batch=4, weights="batch", lr_schedule="cosine", warmup=1)
    res = train_sevae(cfg)
    saved = json.loads((res.run / "config.json").read_text())
    validate(saved, "sevae-config.schema.json", None, "config.json")
    assert (saved["weights"], saved["lr_schedule"], saved["warmup"]) == ("batch", "cosine", 1)
    steps = 4  # 16 training frames, batch 4
    assert res.metrics[0]["lr"] == pytest.approx(lr_at(steps - 1, steps, 1e-4, "cosine", 1)) == pytest.approx(2.5e-5)
    assert res.metrics[0]["train_loss"] > 0
    with pytest.raises(DepthkitError, match="weights"):
        train_sevae(tiny_config(tiny_store, tmp_path / "bad", weights="pooled"))
    with pytest.raises(DepthkitError, match="lr_schedule"):
        train_sevae(tiny_config(tiny_store, tmp_path / "bad", lr_schedule="step"))
    assert not (tmp_path / "bad").exists()


def test_weights_default_to_batch_and_older_runs_resume_per_image() -> None:
    """The default is ``batch`` (measured better on the Table I set); a config.json written
    before that default, without the field, trained per image and resumes so."""
    fresh = SeVAEConfig(store="s.zarr", out="run")
    assert fresh.weights == "batch"
    older = {k: v for k, v in fresh.to_json().items() if k != "weights"}
    assert SeVAEConfig.from_json(older).weights == "image"
    assert SeVAEConfig.from_json(fresh.to_json()).weights == "batch"


def test_the_weighting_parameters_reach_the_loss_and_are_recorded(tiny_store: Path, tmp_path: Path) -> None:
    """``--w-const / --nu-min / --p-min`` set the nu the loss uses. The tiny store's rods have 60
    pixels (nu = 6000/60 = 100): with p_min 100 they weigh 1, so the run is the vanilla VAE's
    step for step; with nu_min 300 every rod pixel weighs 300."""
    vanilla = train_sevae(tiny_config(tiny_store, tmp_path / "vanilla", vanilla=True))
    floor = train_sevae(tiny_config(tiny_store, tmp_path / "p100", p_min=100))
    paper = train_sevae(tiny_config(tiny_store, tmp_path / "paper"))
    heavy = train_sevae(tiny_config(tiny_store, tmp_path / "nu300", nu_min=300.0))
    losses = [r.metrics[0]["train_loss"] for r in (vanilla, floor, paper, heavy)]
    assert losses[0] == pytest.approx(losses[1], rel=1e-6)
    assert losses[1] < losses[2] < losses[3]
    saved = json.loads((heavy.run / "config.json").read_text())
    validate(saved, "sevae-config.schema.json", None, "config.json")
    assert (saved["w_const"], saved["nu_min"], saved["p_min"]) == (6000.0, 300.0, 40)
    for bad in ({"nu_min": 0.0}, {"w_const": math.nan}, {"p_min": -1}):
        with pytest.raises(InputError, match="weight parameters"):
            train_sevae(tiny_config(tiny_store, tmp_path / "refused", **bad))
    assert not (tmp_path / "refused").exists()


def test_non_finite_or_absurd_rates_are_refused_before_the_run_exists(tiny_store: Path, tmp_path: Path) -> None:
    """lr=inf or NaN (and one beyond float32, which torch's Adam cannot take) is refused
    before the run folder exists, rather than training weights into inf."""
    for lr in (math.inf, math.nan, 1e39):
        with pytest.raises(InputError, match="lr"):
            train_sevae(tiny_config(tiny_store, tmp_path / "refused", lr=lr))
    assert not (tmp_path / "refused").exists()


def test_weights_that_became_non_finite_are_never_saved() -> None:
    """The check `train_sevae` and `train_cpn` make before each checkpoint."""
    ranks = Ranks(0, 1, 0, torch.device("cpu"))
    model = torch.nn.Linear(2, 2)
    assert ranks.finite_weights(model)
    with torch.no_grad():
        model.weight[0, 0] = math.inf
    assert not ranks.finite_weights(model)
