"""The environment says no (a file where the store should be, a read-only store, a full
disk): one line naming the path, exit code 2, the store as it was, nothing left staged."""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.common import os_error_line
from cli.main import app
from depthkit.data import make_split
from depthkit.samples.nyu import write_demo_mat
from depthkit.samples.ros import write_recording
from depthkit.store import open_store
from tests.conftest import tree_digest
from tests.ingest.ros.helpers import K, as_units, depth_metres
from tests.label.helpers import synthetic_store
from tests.label.test_coco_read import good_doc
from tests.reliability.helpers import error_line, read_only, sevae_checkpoint, small_disk

runner = CliRunner()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("inputs")
    coco = d / "instances_default.json"
    coco.write_text(json.dumps(good_doc(270, 480)))
    return {
        "bag": write_recording(d / "r.bag", as_units(depth_metres(3), 0.001), intrinsics=K),
        "mat": write_demo_mat(d / "n.mat", n_frames=2),
        "coco": coco,
        "ckpt": sevae_checkpoint(d / "se.pt"),
    }


@pytest.fixture(scope="module")
def unlabeled(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real-camera store without labels (so that `label auto --propose` has work); tests copy it."""
    path = tmp_path_factory.mktemp("unlabeled") / "s.zarr"
    synthetic_store(path, "rec", n=3, kind="realsense", labels=False)
    return path


def _commands(store: Path, inp: dict[str, Path]) -> dict[str, list[str]]:
    s = str(store)
    return {
        "init": ["init", s],
        "ingest realsense": ["ingest", "realsense", s, str(inp["bag"])],
        "ingest nyu": ["ingest", "nyu", s, str(inp["mat"])],
        "ingest sim": ["ingest", "sim", s, "--frames-per-world", "2"],
        "episodes collect": ["episodes", "collect", s, "--episodes", "1", "--timeout", "1"],
        "label auto": ["label", "auto", s, "--propose"],
        "label import": ["label", "import", s, str(inp["coco"])],
        "split": ["split", s],
        "encode": ["encode", s, "--checkpoint", str(inp["ckpt"])],
        "migrate": ["migrate", s],
    }


@pytest.mark.parametrize(
    "command", ["init", "ingest realsense", "ingest nyu", "ingest sim", "episodes collect", "label auto", "split"]
)
def test_store_path_is_a_file(tmp_path: Path, inputs: dict[str, Path], command: str) -> None:
    store = tmp_path / "store.zarr"
    store.write_text("a file, not a store\n")
    line = error_line(runner.invoke(app, _commands(store, inputs)[command]))
    assert str(store) in line and any(w in line for w in ("is a file", "not a folder", "not a depthkit store")), line
    assert store.read_text() == "a file, not a store\n"


@pytest.mark.parametrize(
    "command", ["ingest realsense", "ingest nyu", "ingest sim", "label auto", "label import", "split", "encode"]
)
def test_read_only_store(tmp_path: Path, inputs: dict[str, Path], unlabeled: Path, command: str) -> None:
    store = tmp_path / "s.zarr"
    shutil.copytree(unlabeled, store)
    before = tree_digest(store)
    with read_only(store):
        line = error_line(runner.invoke(app, _commands(store, inputs)[command]))
    assert str(store) in line and ("Read-only file system" in line or "Permission denied" in line), line
    assert tree_digest(store) == before


def _fill(disk: Path, keep: int = 0) -> None:
    """Fill the disk to the last block but `keep` bytes."""
    fd = os.open(disk / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while os.write(fd, b"\0" * 512):
            pass
    except OSError:
        pass
    finally:
        os.close(fd)
    if keep:
        os.truncate(disk / "filler", max(os.path.getsize(disk / "filler") - keep, 0))


@pytest.mark.parametrize(
    ("command", "keep"), [("ingest nyu", 96 << 10), ("ingest realsense", 0), ("label import", 0), ("encode", 0)]
)
def test_full_disk_cleans_its_staging(
    tmp_path: Path, inputs: dict[str, Path], unlabeled: Path, command: str, keep: int
) -> None:
    """The disk fills up under the command (at once, or part way through an ingest)."""
    with small_disk(tmp_path / "disk", "8m") as disk:
        store = disk / "s.zarr"
        shutil.copytree(unlabeled, store)
        _fill(disk, keep)
        before = tree_digest(store)
        r = runner.invoke(app, _commands(store, inputs)[command])
        assert r.exit_code == 2, r.output
        assert "No space left on device" in r.output and str(store) in r.output and "Traceback" not in r.output
        assert len([line for line in r.output.splitlines() if line.strip()]) == 1, r.output
        assert tree_digest(store) == before
        assert not open_store(store).stale_staging()


def test_full_disk_at_init_leaves_no_store(tmp_path: Path) -> None:
    with small_disk(tmp_path / "disk", "4k") as disk:
        _fill(disk)
        line = error_line(runner.invoke(app, ["init", str(disk / "s.zarr")]))
        assert "No space left on device" in line and str(disk) in line
        assert not (disk / "s.zarr" / "zarr.json").exists()


def test_export_under_a_file(tmp_path: Path) -> None:
    store = tmp_path / "s.zarr"
    synthetic_store(store, "rec", n=3)
    make_split(open_store(store, "a"), name="default", val=0.5, seed=0)
    blocker = tmp_path / "exports"
    blocker.write_text("")
    for fmt in ("hdf5", "zarr"):
        line = error_line(
            runner.invoke(app, ["export", str(store), str(blocker / "deep" / f"v.{fmt}"), "--format", fmt])
        )
        assert line == f"error: {blocker}: is a file, where a folder is needed"


def test_os_error_line_names_a_path() -> None:
    assert os_error_line(OSError(errno.ENOSPC, "No space left on device"), {"store": "s.zarr"}) == (
        "s.zarr: No space left on device"
    )
    assert os_error_line(PermissionError(errno.EACCES, "Permission denied", "/x/y")) == "/x/y: Permission denied"
    assert os_error_line(OSError(errno.EXDEV, "Invalid cross-device link", "/a", None, "/b")) == (
        "/a -> /b: Invalid cross-device link"
    )
