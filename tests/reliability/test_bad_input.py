"""The bad-input corpus: every file a hostile user could hand a command, built here.

Each case is a command line, the fragment its one-line error must contain and the store it
must leave byte for byte as it was (exit code 2, no traceback, nothing left in staging).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cli.main import app
from depthkit.data import make_split
from depthkit.ingest.ros import ingest_recording
from depthkit.models.cpn import CPNConfig
from depthkit.samples.nyu import write_demo_mat
from depthkit.samples.ros import write_recording
from depthkit.store import open_store
from tests.conftest import tree_digest
from tests.ingest.ros import test_bad_input as bags
from tests.ingest.ros.helpers import K, as_units, depth_metres, small_store
from tests.label.helpers import synthetic_store
from tests.label.test_coco_read import good_doc
from tests.reliability.helpers import cpn_checkpoint, error_line, sevae_checkpoint

runner = CliRunner()
Case = Callable[[Path, Path], tuple[list[str], str]]  # (tmp, store) -> (arguments, fragment)


# -- recordings (a 27x48 store holding one recording) -----------------------------------------
def _bag(make: Callable[[Path], Path], fragment: str) -> Case:
    def case(tmp: Path, store: Path) -> tuple[list[str], str]:
        return ["ingest", "realsense", str(store), str(make(tmp))], fragment

    return case


# -- NYU .mat files ------------------------------------------------------------------------------
def _mat_truncated(tmp: Path, store: Path) -> tuple[list[str], str]:
    p = write_demo_mat(tmp / "cut.mat", n_frames=2)
    p.write_bytes(p.read_bytes()[:4096])
    return ["ingest", "nyu", str(store), str(p)], str(p)


def _mat_text(tmp: Path, store: Path) -> tuple[list[str], str]:
    p = tmp / "notes.mat"
    p.write_text("depths = [1 2 3]\n")
    return ["ingest", "nyu", str(store), str(p)], str(p)


def _mat_no_depths(tmp: Path, store: Path) -> tuple[list[str], str]:
    p = tmp / "labels_only.mat"
    with h5py.File(p, "w") as f:
        f["labels"] = np.zeros((1, 64, 48), np.uint16)
    return ["ingest", "nyu", str(store), str(p)], str(p)


def _mat_huge_dims(tmp: Path, store: Path) -> tuple[list[str], str]:
    p = write_demo_mat(tmp / "huge.mat", n_frames=1)
    with h5py.File(p, "a") as f:
        del f["depths"]
        f.create_dataset("depths", shape=(1, 100_000, 100_000), dtype="f4", chunks=(1, 64, 64))
    return ["ingest", "nyu", str(store), str(p)], str(p)


# -- COCO files (a 270x480 store) ---------------------------------------------------------------
def _coco(where: Callable[[dict], None], fragment: str) -> Case:
    def case(tmp: Path, store: Path) -> tuple[list[str], str]:
        doc = good_doc(270, 480)
        where(doc)
        p = tmp / "instances_default.json"
        p.write_text(json.dumps(doc))
        return ["label", "import", str(store), str(p)], fragment

    return case


def _poly(value: float) -> Callable[[dict], None]:
    return lambda d: d["annotations"][2].update(segmentation=[[1.0, 1.0, value, 1.0, 20.0, 5.0]])


# -- checkpoints (`encode` a 270x480 store; `export-model` for CPNs) ----------------------------
def _ckpt(make: Callable[[Path], Path], fragment: str, command: str = "encode") -> Case:
    def case(tmp: Path, store: Path) -> tuple[list[str], str]:
        p = make(tmp)
        if command == "encode":
            return ["encode", str(store), "--checkpoint", str(p)], fragment
        return ["export-model", str(p), str(tmp / "out.onnx")], fragment

    return case


class Payload:
    """Unpickling this would run code: a weights-only load must refuse it."""


def _pickled(tmp: Path) -> Path:
    torch.save({"format": "depthkit.sevae-checkpoint", "version": 1, "config": Payload()}, tmp / "evil.pt")
    return tmp / "evil.pt"


def _junk(tmp: Path) -> Path:
    (tmp / "junk.pt").write_bytes(b"PK\x03\x04 not a zip")
    return tmp / "junk.pt"


def _empty(tmp: Path) -> Path:
    (tmp / "empty.pt").write_bytes(b"")
    return tmp / "empty.pt"


def _edited(tmp: Path, **changes: object) -> Path:
    state = torch.load(sevae_checkpoint(tmp / "base.pt"), weights_only=True)
    for k, v in changes.items():
        if v is None:
            state.pop(k)
        else:
            state[k] = v
    torch.save(state, tmp / "edited.pt")
    return tmp / "edited.pt"


def _cpn_config(**changes: int) -> dict[str, int]:
    return CPNConfig().to_dict() | changes


CASES: dict[str, tuple[str, Case]] = {
    "bag truncated": ("frames", _bag(bags.truncated, "unreadable or corrupt")),
    "bag corrupt": ("frames", _bag(bags.corrupt, "unreadable or corrupt")),
    "bag not a bag": ("frames", _bag(bags.not_a_bag, "not a ROS bag, MCAP or realsense-viewer recording")),
    "mcap truncated": ("frames", _bag(bags.truncated_mcap, "unreadable or corrupt")),
    "bag empty": ("frames", _bag(bags.empty, "recording is empty")),
    "bag unknown encoding": ("frames", _bag(bags.unknown_encoding, "unsupported depth encoding")),
    "mat truncated": ("frames", _mat_truncated),
    "mat text": ("frames", _mat_text),
    "mat without depths": ("frames", _mat_no_depths),
    "mat 100000x100000 frames": ("frames", _mat_huge_dims),
    "coco polygon 1e308": ("labels", _coco(_poly(1e308), "outside the 480x270 image")),
    "coco polygon nan": ("labels", _coco(_poly(float("nan")), "not finite")),
    "coco polygon 1e8": ("labels", _coco(_poly(1e8), "outside the 480x270 image")),
    "coco rle 2**40": (
        "labels",
        _coco(lambda d: d["annotations"][0]["segmentation"].update(counts=[2**40, 4]), "above the maximum"),
    ),
    "coco list id": ("labels", _coco(lambda d: d["annotations"][0].update(id=[1]), "must be of type integer")),
    "coco dict image id": ("labels", _coco(lambda d: d["images"][0].update(id={}), "must be of type integer")),
    "checkpoint pickled object": ("labels", _ckpt(_pickled, "holds objects other than tensors")),
    "checkpoint junk": ("labels", _ckpt(_junk, "not a readable checkpoint")),
    "checkpoint empty": ("labels", _ckpt(_empty, "not a readable checkpoint")),
    "checkpoint of a cpn": (
        "labels",
        _ckpt(lambda t: cpn_checkpoint(t / "cpn.pt"), "not a depthkit sevae checkpoint"),
    ),
    "checkpoint missing config": ("labels", _ckpt(lambda t: _edited(t, config=None), "lacks 'config'")),
    "checkpoint config not a dict": ("labels", _ckpt(lambda t: _edited(t, config=[1, 2]), "malformed 'config'")),
    "checkpoint wrong size": (
        "labels",
        # the 3.75 M network of 135x240 (strided grids) under a 270x480 config
        _ckpt(lambda t: sevae_checkpoint(t / "w.pt", size="270x480", grids="strided"), "weights do not fit"),
    ),
    "checkpoint huge size": (
        "labels",
        _ckpt(lambda t: sevae_checkpoint(t / "h.pt", size="100000x100000"), "exceeds 4096 pixels"),
    ),
    "checkpoint weights not tensors": ("labels", _ckpt(lambda t: _edited(t, model={"w": 1}), "not a dict of tensors")),
    "checkpoint missing weights": ("labels", _ckpt(lambda t: _edited(t, model=None), "not a dict of tensors")),
    "cpn missing model_config": (
        "labels",
        _ckpt(lambda t: cpn_checkpoint(t / "c.pt", model_config=None), "'model_config'", "export"),
    ),
    "cpn huge widths": (
        "labels",
        _ckpt(
            lambda t: cpn_checkpoint(t / "c.pt", model_config=_cpn_config(latent_fc=10**9)),
            "malformed 'model_config'",
            "export",
        ),
    ),
    "cpn wrong weights": (
        "labels",
        _ckpt(lambda t: cpn_checkpoint(t / "c.pt", model_config=_cpn_config(latent_fc=64)), "do not fit", "export"),
    ),
    # options
    "encode --batch 0": (
        "labels",
        lambda t, s: (
            ["encode", str(s), "--checkpoint", str(sevae_checkpoint(t / "ok.pt")), "--batch", "0"],
            "--batch",
        ),
    ),
    "eval nav --workers 0": (
        "labels",
        lambda t, s: (["eval", "nav", "--cpn", "oracle", "--workers", "0", "--out", str(t / "nav")], "--workers"),
    ),
    # paths: a file where a folder belongs
    "export under a file": (
        "split",
        lambda t, s: (["export", str(s), str(_file(t) / "val.h5"), "--format", "hdf5"], "is a file"),
    ),
    "label export under a file": (
        "labels",
        lambda t, s: (["label", "export", str(s), str(_file(t) / "o")], "is a file"),
    ),
    "preview under a file": ("labels", lambda t, s: (["preview", str(s), str(_file(t) / "p.png")], "is a file")),
}


def _file(tmp: Path) -> Path:
    p = tmp / "a-file"
    p.write_text("not a folder\n")
    return p


def _make_store(kind: str, path: Path) -> Path:
    if kind == "frames":
        bag = write_recording(path.parent / "good.bag", as_units(depth_metres(2), 0.001), intrinsics=K)
        ingest_recording(small_store(path), bag)
    else:
        synthetic_store(path, "rec", n=3)
        if kind == "split":
            make_split(open_store(path, "a"), name="default", val=0.5, seed=0)
    return path


@pytest.fixture(scope="module")
def templates(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], Path]:
    """One store of each kind per module, built on first use; tests get copies."""
    made: dict[str, Path] = {}

    def get(kind: str) -> Path:
        if kind not in made:
            made[kind] = _make_store(kind, tmp_path_factory.mktemp(kind) / "s.zarr")
        return made[kind]

    return get


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_one_line_store_unchanged(tmp_path: Path, templates: Callable[[str], Path], name: str) -> None:
    kind, case = CASES[name]
    store = tmp_path / "s.zarr"
    shutil.copytree(templates(kind), store)
    inputs = tmp_path / "in"
    inputs.mkdir()
    args, fragment = case(inputs, store)
    before = tree_digest(store)
    line = error_line(runner.invoke(app, args))
    assert fragment in line and "weights_only" not in line, line
    assert tree_digest(store) == before
    assert not open_store(store).stale_staging()
