from __future__ import annotations

from pathlib import Path

import pytest
import torch

from depthkit.errors import InputError
from depthkit.models.checkpoint import save_checkpoint
from depthkit.models.cpn import CPN, CPNConfig
from depthkit.models.load import checkpoint_kind, load_cpn, load_model
from depthkit.models.sevae import SeVAE, SeVAEModelConfig


def _weights(h: int = 135, w: int = 240) -> dict[str, torch.Tensor]:
    torch.manual_seed(0)
    return SeVAE(h, w).state_dict()


def test_model_config_builds_the_model(tmp_path: Path) -> None:
    config = SeVAEModelConfig(size="135x240", vanilla=True)
    path = save_checkpoint(tmp_path / "new.pt", {"model_config": config.to_dict(), "model": _weights()})
    model, got = load_model(path)
    assert got == config and got.kind == "vanilla-vae" and model.size == (135, 240) and not model.training
    assert checkpoint_kind(path) == "sevae"


def test_a_checkpoint_without_model_config_loads_from_its_run_config(tmp_path: Path) -> None:
    run_config = {"store": "s.zarr", "out": "run", "size": "135x240", "vanilla": False, "epochs": 3}
    path = save_checkpoint(tmp_path / "old.pt", {"epoch": 3, "config": run_config, "model": _weights()})
    model, got = load_model(path)
    assert got == SeVAEModelConfig(size="135x240", vanilla=False)
    for k, v in _weights().items():
        assert torch.equal(model.state_dict()[k], v)


def test_malformed_model_configs_are_named(tmp_path: Path) -> None:
    bad = save_checkpoint(tmp_path / "bad.pt", {"model_config": {"size": 135}, "model": _weights()})
    with pytest.raises(InputError, match="malformed 'model_config'"):
        load_model(bad)
    huge = save_checkpoint(tmp_path / "huge.pt", {"model_config": {"size": "9000x9000"}, "model": _weights()})
    with pytest.raises(InputError, match="exceeds 4096 pixels"):
        load_model(huge)


def test_cpn_checkpoints_load_and_are_told_apart(tmp_path: Path) -> None:
    torch.manual_seed(0)
    state = {"model_config": CPNConfig().to_dict(), "model": CPN(CPNConfig()).state_dict()}
    path = save_checkpoint(tmp_path / "cpn.pt", state, kind="cpn")
    model, saved = load_cpn(path)
    assert isinstance(model, CPN) and not model.training and saved["format"] == "depthkit.cpn-checkpoint"
    assert checkpoint_kind(path) == "cpn"
    (tmp_path / "junk.pt").write_bytes(b"junk")
    assert checkpoint_kind(tmp_path / "junk.pt") is None
    with pytest.raises(InputError, match="not a depthkit sevae checkpoint"):
        load_model(path)


def test_a_checkpoint_from_before_the_papers_grids_loads_with_its_own(tmp_path: Path) -> None:
    """A 135x240 seVAE trained when the grids shrank with the input (3.75 M parameters) is
    read back as trained; one whose weights fit neither network is told in one line."""
    torch.manual_seed(0)
    old = SeVAE(135, 240, grids="strided")
    legacy = {"size": "135x240", "vanilla": False, "latent_dim": 128}  # model_config without grids
    path = save_checkpoint(tmp_path / "old.pt", {"model_config": legacy, "model": old.state_dict()})
    model, got = load_model(path)
    assert got.grids == "strided" and model.geometry.code_grid == (1, 2)
    x = torch.rand(1, 1, 135, 240)
    assert torch.equal(model.encode(x), old.eval().encode(x))
    new = save_checkpoint(
        tmp_path / "new.pt", {"model_config": SeVAEModelConfig("135x240").to_dict(), "model": _weights()}
    )
    assert load_model(new)[1].grids == "paper"
    wrong = {"model_config": {**legacy, "grids": "paper"}, "model": old.state_dict()}
    with pytest.raises(InputError, match="weights do not fit"):
        load_model(save_checkpoint(tmp_path / "wrong.pt", wrong))
