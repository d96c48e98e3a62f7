"""--precision: bf16 autocast where it is native, fp32 everywhere that is stored."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from depthkit.errors import InputError
from depthkit.models import SeVAE
from depthkit.models.checkpoint import load_checkpoint
from depthkit.models.cpn import CPN
from depthkit.models.latents import encode_store, read_latents
from depthkit.models.precision import autocast, bf16_supported, channels_last, resolve_precision, to_layout
from depthkit.planning.planner import PlannerConfig, cpn_scorer
from depthkit.store import open_store
from depthkit.train import TrainResult, train_sevae
from tests.train.conftest import tiny_config


def _cpu_flags() -> set[str]:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def test_auto_is_bf16_only_where_the_cpu_multiplies_bf16() -> None:
    native = bool(_cpu_flags() & {"amx_bf16", "avx512_bf16"}) if Path("/proc/cpuinfo").is_file() else None
    if native is not None:
        assert bf16_supported("cpu") == native
    assert resolve_precision("auto", "cpu") == ("bf16" if bf16_supported("cpu") else "fp32")
    assert resolve_precision("fp32") == "fp32" and resolve_precision("bf16") == "bf16"
    with pytest.raises(InputError, match="--precision must be one of auto, fp32, bf16, got 'fp16'"):
        resolve_precision("fp16")


def test_bf16_forward_is_close_to_fp32_and_channels_last_changes_nothing() -> None:
    torch.manual_seed(0)
    model = SeVAE(135, 240).eval()
    x = torch.rand(2, 1, 135, 240)
    with torch.no_grad():
        ref = model.encode(x)
        channels_last(model)
        assert model.encoder.stem0.weight.is_contiguous(memory_format=torch.channels_last)
        same = model.encode(to_layout(x))
        with autocast("bf16"):
            low = model.encode(to_layout(x))
    torch.testing.assert_close(same, ref, rtol=1e-4, atol=1e-5)
    assert low.dtype == torch.bfloat16
    assert float((low.float() - ref).abs().max()) < 0.05 * float(ref.abs().max()) + 1e-3
    assert model.encoder.stem0.weight.dtype == torch.float32  # autocast leaves the parameters fp32


def test_bf16_training_keeps_fp32_state_and_learns_like_fp32(tiny_store: Path, tmp_path: Path) -> None:
    runs = {p: train_sevae(tiny_config(tiny_store, tmp_path / p, epochs=1, precision=p)) for p in ("fp32", "bf16")}
    state = load_checkpoint(runs["bf16"].checkpoint)
    assert all(t.dtype == torch.float32 for t in state["model"].values())
    moments = [v for s in state["optimizer"]["state"].values() for v in s.values() if torch.is_tensor(v) and v.ndim]
    assert moments and all(t.dtype == torch.float32 for t in moments)
    assert json.loads((tmp_path / "bf16" / "config.json").read_text())["precision"] == "bf16"
    v32, v16 = runs["fp32"].metrics[-1]["val_loss"], runs["bf16"].metrics[-1]["val_loss"]
    assert math.isfinite(v16) and abs(v16 - v32) / v32 < 0.05


def test_training_does_not_flip_unless_asked(tiny_store: Path, tmp_path: Path, monkeypatch) -> None:
    import depthkit.train.sevae as sevae_mod

    made: list[tuple[str, bool]] = []
    real = sevae_mod.StoreDataset

    class Recording(real):  # type: ignore[misc,valid-type]
        def __init__(self, *args, flip: bool = False, **kw) -> None:
            made.append((args[2], flip))
            super().__init__(*args, flip=flip, **kw)

    monkeypatch.setattr(sevae_mod, "StoreDataset", Recording)
    train_sevae(tiny_config(tiny_store, tmp_path / "plain"))
    assert ("train", False) in made and ("train", True) not in made
    made.clear()
    train_sevae(tiny_config(tiny_store, tmp_path / "flipped", flip=True))
    assert ("train", True) in made


def test_encode_in_bf16_writes_fp32_latents_close_to_fp32(
    tiny_store: Path, trained: TrainResult, tmp_path: Path
) -> None:
    store = tmp_path / "s.zarr"
    shutil.copytree(tiny_store, store)
    sid = open_store(store).shard_ids()[0]
    dict(encode_store(store, trained.checkpoint, precision="fp32"))
    ref = read_latents(store, sid)
    dict(encode_store(store, trained.checkpoint, precision="bf16"))
    low = read_latents(store, sid)
    assert low.dtype == np.float32 and low.shape == ref.shape
    assert np.abs(low - ref).max() < 0.05 * np.abs(ref).max() + 1e-3
    with pytest.raises(InputError, match="--precision"):
        dict(encode_store(store, trained.checkpoint, precision="half"))


def test_cpn_scorer_in_bf16_matches_fp32() -> None:
    torch.manual_seed(3)
    model = CPN().eval()
    latent = torch.randn(128)
    states = np.random.default_rng(0).normal(size=(13, 6)).astype(np.float32)
    seqs = PlannerConfig().library.sequences(1.0, 15)
    ref = cpn_scorer(model, latent)(states, seqs)
    low = cpn_scorer(model, latent, "bf16")(states, seqs)
    assert low.dtype == np.float32 and np.abs(low - ref).max() < 0.03


def test_cli_rejects_an_unknown_precision_in_one_line(tiny_store: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from cli.main import app

    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["train", "sevae", str(tiny_store), "--out", str(out), "--precision", "fp16"])
    assert r.exit_code == 2, r.output
    lines = [line for line in r.output.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and "fp16" in lines[0] and "Traceback" not in r.output
    assert not (out / "last.pt").exists()
