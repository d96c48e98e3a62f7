from __future__ import annotations

from pathlib import Path

import pytest
import torch

from depthkit.errors import InputError
from depthkit.models.checkpoint import load_checkpoint, save_checkpoint


def test_round_trip_and_kinds(tmp_path: Path) -> None:
    state = {"epoch": 3, "model": {"w": torch.arange(4.0)}, "metrics": [{"loss": 1.5}]}
    path = save_checkpoint(tmp_path / "a" / "last.pt", state)
    got = load_checkpoint(path)
    assert got["epoch"] == 3 and torch.equal(got["model"]["w"], torch.arange(4.0))
    assert got["format"] == "depthkit.sevae-checkpoint"
    assert [p.name for p in path.parent.iterdir()] == ["last.pt"]  # no temporary left behind
    with pytest.raises(InputError, match="not a depthkit cpn checkpoint"):
        load_checkpoint(path, kind="cpn")
    other = save_checkpoint(tmp_path / "c.pt", state, kind="cpn")
    assert load_checkpoint(other, kind="cpn")["epoch"] == 3


class Payload:
    """An arbitrary class: unpickling it would run code, so weights_only loading refuses."""


def test_rejects_pickled_objects_and_garbage(tmp_path: Path) -> None:
    torch.save({"format": "depthkit.sevae-checkpoint", "obj": Payload()}, tmp_path / "evil.pt")
    with pytest.raises(InputError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "evil.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(InputError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")
