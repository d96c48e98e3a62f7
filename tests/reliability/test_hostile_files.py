"""Hostile input files: each is one line naming the problem, exit code 2, the store as it was.

COCO files that would take gigabytes to parse or never end, attributes JSON cannot hold,
checkpoints that inflate far beyond their model, NYU files whose arrays are links or whose
labels are negative; and NYU scenes whose names clean to the same id, which now ingest as
separate shards with counts that match the store.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from depthkit.samples.nyu import write_demo_mat
from depthkit.store import open_store
from tests.conftest import tree_digest
from tests.label.helpers import synthetic_store
from tests.label.test_coco_read import good_doc
from tests.models.test_checkpoint import inflating_cpn, pickle_bomb
from tests.reliability.helpers import error_line, sevae_checkpoint, shard_digests

runner = CliRunner()
Case = Callable[[Path, Path], tuple[list[str], str]]  # (inputs folder, store) -> (arguments, fragment)


# -- COCO (29.14: size, nesting, files that are no files; 29.15: attributes) ----------------------
def _coco_text(text: str, fragment: str, *options: str) -> Case:
    def case(tmp: Path, store: Path) -> tuple[list[str], str]:
        p = tmp / "instances_default.json"
        p.write_text(text)
        return ["label", "import", str(store), str(p), *options], fragment

    return case


def _dense_groups() -> str:
    return '{"images": [], "annotations": [' + ",".join(["[[[[0]]]]"] * 20_000) + "]}"


def _fifo(tmp: Path, store: Path) -> tuple[list[str], str]:
    p = tmp / "pipe.json"
    os.mkfifo(p)
    return ["label", "import", str(store), str(p)], "not a regular file"


def _width_nan() -> str:
    doc = good_doc(270, 480)
    doc["annotations"][2]["attributes"] = {"thin": True, "width_m": float("nan")}
    return json.dumps(doc)


def _width_negative() -> str:
    doc = good_doc(270, 480)
    doc["annotations"][0]["attributes"] = {"width_m": -3}
    return json.dumps(doc)


# -- checkpoints (30.8) --------------------------------------------------------------------------
def _cut(tmp: Path) -> Path:
    p = sevae_checkpoint(tmp / "cut.pt")
    p.write_bytes(p.read_bytes()[:4096])
    return p


# -- NYU files (30.9) ----------------------------------------------------------------------------
def _nyu(edit: Callable[[h5py.File, Path], None], fragment: str) -> Case:
    def case(tmp: Path, store: Path) -> tuple[list[str], str]:
        p = write_demo_mat(tmp / "nyu_depth_v2_labeled.mat", n_frames=4)
        with h5py.File(p, "r+") as f:
            edit(f, tmp)
        return ["ingest", "nyu", str(store), str(p)], fragment

    return case


def _signed_labels(f: h5py.File, _tmp: Path) -> None:
    values = f["labels"][()].astype(np.int16)
    values[3, 300, 200] = -1  # in the last scene: the first is committed, then rolled back
    del f["labels"]
    f.create_dataset("labels", data=values)


def _link_loop(f: h5py.File, _tmp: Path) -> None:
    del f["depths"]
    f["depths"] = h5py.SoftLink("/loop")
    f["loop"] = h5py.SoftLink("/depths")


def _external(f: h5py.File, tmp: Path) -> None:
    other = tmp / "other.h5"
    with h5py.File(other, "w") as o:
        o.create_dataset("depths", data=f["depths"][()])
    del f["depths"]
    f["depths"] = h5py.ExternalLink(str(other), "/depths")


CASES: dict[str, Case] = {
    "coco nested too deep": _coco_text('{"images": [], "annotations": [' + "[" * 50 + "]" * 50 + "]}", "deeper than 8"),
    "coco dense [[[[0]]]] groups": _coco_text(_dense_groups(), "lists and objects in the first"),
    "coco over --max-json-mb": _coco_text(
        json.dumps(good_doc(270, 480)), "allowed (--max-json-mb)", "--max-json-mb", "0.0005"
    ),
    "coco /dev/zero": lambda t, s: (["label", "import", str(s), "/dev/zero"], "/dev/zero: not a regular file"),
    "coco fifo": _fifo,
    "coco width_m NaN": _coco_text(_width_nan(), "annotation 3: attributes.width_m is NaN (not finite"),
    "coco width_m negative": _coco_text(
        _width_negative(), "annotation 1: attributes.width_m: is -3, below the minimum"
    ),
    "checkpoint tensors beyond its model": (
        lambda t, s: (["export-model", str(inflating_cpn(t / "big.pt")), str(t / "cpn.onnx")], "tensors inflate to")
    ),
    "checkpoint data.pkl bomb": (
        lambda t, s: (["encode", str(s), "--checkpoint", str(pickle_bomb(t / "bomb.pt"))], "data.pkl inflates to")
    ),
    "checkpoint truncated": (
        lambda t, s: (["encode", str(s), "--checkpoint", str(_cut(t))], "not a zip archive, or truncated")
    ),
    "nyu int16 labels -1": _nyu(_signed_labels, "class index -1 in 'labels'"),
    "nyu depths soft-link loop": _nyu(_link_loop, "'depths' is a soft link that loops"),
    "nyu depths external link": _nyu(_external, "'depths' is an external link to"),
}


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 270x480 store of one labeled shard, built once; tests get copies."""
    path = tmp_path_factory.mktemp("hostile") / "s.zarr"
    synthetic_store(path, "rec", n=3)
    return path


@pytest.mark.parametrize("name", sorted(CASES))
def test_hostile_file_one_line_store_unchanged(tmp_path: Path, template: Path, name: str) -> None:
    store = tmp_path / "s.zarr"
    shutil.copytree(template, store)
    inputs = tmp_path / "in"
    inputs.mkdir()
    args, fragment = CASES[name](inputs, store)
    before, shards = tree_digest(store), shard_digests(store)
    line = error_line(runner.invoke(app, args))
    assert fragment in line, line
    assert tree_digest(store) == before and shard_digests(store) == shards
    assert not open_store(store).stale_staging()


def test_nyu_scenes_that_clean_alike_are_each_stored(tmp_path: Path, template: Path) -> None:
    """30.2: ``kitchen/1`` and ``kitchen-1`` were one id; the run said 2 shards, the store held 1."""
    store = tmp_path / "s.zarr"
    shutil.copytree(template, store)
    mat = write_demo_mat(tmp_path / "alike.mat", n_frames=2, scenes=["kitchen/1", "kitchen-1"])
    before = shard_digests(store)
    for extra in ([], ["--replace"]):
        r = runner.invoke(app, ["ingest", "nyu", str(store), str(mat), *extra])
        assert r.exit_code == 0 and "wrote 2 shard(s), 2 frames" in r.output, r.output
        nyu = [s for s in open_store(store).shards() if s.id not in before]
        assert sorted(s.sequence for s in nyu) == ["kitchen-1", "kitchen/1"] and all(s.n_frames == 1 for s in nyu)
    assert {k: v for k, v in shard_digests(store).items() if k in before} == before
