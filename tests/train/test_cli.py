from __future__ import annotations

import shutil
from pathlib import Path

import typer
from typer.testing import CliRunner

from cli.train import register
from depthkit.models.checkpoint import load_checkpoint
from depthkit.train import TrainResult


def _app() -> typer.Typer:
    app = typer.Typer()
    register(app)
    return app


def test_train_sevae_command(tiny_store: Path, trained: TrainResult, tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "run"
    args = [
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
        "--vanilla",
        "--size",
        "135x240",
    ]
    res = runner.invoke(_app(), args)
    assert res.exit_code == 0, res.output
    assert "epoch 1/1" in res.output and "checkpoint:" in res.output
    state = load_checkpoint(out / "last.pt")
    assert state["epoch"] == 1 and state["config"]["vanilla"] is True
    again = runner.invoke(_app(), args)
    assert again.exit_code == 2 and "--resume" in again.output
    mismatch = runner.invoke(
        _app(),
        ["train", "sevae", str(tiny_store), "--out", str(trained.run), "--epochs", "3", "--beta", "2", "--resume"],
    )
    assert mismatch.exit_code == 2 and "beta" in mismatch.output


def test_resume_takes_the_runs_own_options(tiny_store: Path, trained: TrainResult, tmp_path: Path) -> None:
    from depthkit.train import resume_config

    cfg = resume_config(trained.run, epochs=5)
    assert cfg.resume and cfg.epochs == 5 and cfg.batch == 8 and cfg.workers == 0 and cfg.size == "135x240"
    nothing = CliRunner().invoke(_app(), ["train", "sevae", str(tiny_store), "--out", str(tmp_path / "x"), "--resume"])
    assert nothing.exit_code == 2 and "nothing to resume" in nothing.output
    changed = CliRunner().invoke(
        _app(), ["train", "sevae", str(tiny_store), "--out", str(trained.run), "--nu-min", "50", "--resume"]
    )
    assert changed.exit_code == 2 and "nu_min" in changed.output  # the weighting is the run's own


def test_eval_encode_and_export_commands(tiny_store: Path, trained: TrainResult, tmp_path: Path) -> None:
    runner = CliRunner()
    ev = tmp_path / "ev"
    res = runner.invoke(
        _app(), ["eval", "recon", str(tiny_store), "--checkpoint", str(trained.checkpoint), "--fft", "--out", str(ev)]
    )
    assert res.exit_code == 0, res.output
    assert "Semantic pixels" in res.output and (ev / "recon.csv").is_file() and (ev / "recon.png").is_file()
    bad = runner.invoke(_app(), ["eval", "recon", str(tiny_store), "--side", "test", "--fft"])
    assert bad.exit_code == 2 and "--side" in bad.output
    store = tmp_path / "s.zarr"
    shutil.copytree(tiny_store, store)
    res = runner.invoke(_app(), ["encode", str(store), "--checkpoint", str(trained.checkpoint)])
    assert res.exit_code == 0, res.output
    assert "latents of 32 frames in 4 shards" in res.output  # one line for the whole store
    res = runner.invoke(_app(), ["export-model", str(trained.checkpoint), str(tmp_path / "enc.onnx")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "enc.onnx").is_file() and "max |onnx - torch|" in res.output
    missing = runner.invoke(_app(), ["export-model", str(tmp_path / "nope.pt"), str(tmp_path / "x.onnx")])
    assert missing.exit_code == 2 and "no such checkpoint" in missing.output
