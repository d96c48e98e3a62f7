from __future__ import annotations

from pathlib import Path

import pytest
import torch

from depthkit.data import make_split
from depthkit.store import create_store
from depthkit.train import SeVAEConfig, TrainResult, train_sevae
from tests.data.conftest import add_sequence

torch.set_num_threads(2)


@pytest.fixture(autouse=True)
def quiet(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DEPTHKIT_QUIET", "1")


@pytest.fixture(scope="session")
def tiny_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """135x240, four sequences of 8 frames with rods; split 'default' puts one sim and one
    realsense sequence on each side. Shared: tests that write to it must copy it."""
    path = tmp_path_factory.mktemp("store") / "tiny.zarr"
    store = create_store(path, height=135, width=240)
    for i in range(4):
        add_sequence(store, f"seq{i}", 8, kind="sim" if i % 2 else "realsense", rods=True, seed=i)
    make_split(store, name="default", val=0.5, seed=0)
    return path


def tiny_config(store: Path, out: Path, **kw: object) -> SeVAEConfig:
    base: dict[str, object] = {"epochs": 1, "batch": 8, "workers": 0}
    return SeVAEConfig(store=str(store), out=str(out), **(base | kw))  # type: ignore[arg-type]


@pytest.fixture(scope="session")
def trained(tiny_store: Path, tmp_path_factory: pytest.TempPathFactory) -> TrainResult:
    """A two-epoch seVAE run on `tiny_store`. Shared: tests that write to it must copy it."""
    import os

    os.environ["DEPTHKIT_QUIET"] = "1"
    out = tmp_path_factory.mktemp("runs") / "se"
    return train_sevae(tiny_config(tiny_store, out, epochs=2))
