"""Output paths that are not regular files: devices, fifos and links to them are refused with one
line (exit 2) and left as they were; a link to a regular file is written through and stays a
link; a file is replaced in one step, and a failed write removes only what it created."""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from depthkit.data import make_split
from depthkit.store import open_store
from tests.label.helpers import synthetic_store
from tests.reliability.helpers import error_line, small_disk

runner = CliRunner()


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("store") / "s.zarr"
    synthetic_store(path, "rec", n=3)
    make_split(open_store(path, "a"), name="default", val=0.5, seed=0)
    return path


def _char_device(path: Path) -> Path:
    """A character device node like /dev/null (root only), made in the test's own folder."""
    if os.geteuid() != 0:
        pytest.skip("making a device node needs root")
    null = os.stat("/dev/null").st_rdev
    try:
        os.mknod(path, 0o666 | stat.S_IFCHR, null)
    except PermissionError:
        pytest.skip("this container may not make device nodes")
    return path


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


Command = Callable[[Path, Path], list[str]]
COMMANDS: dict[str, Command] = {
    "export --overwrite": lambda s, out: ["export", str(s), str(out), "--side", "train", "--overwrite"],
    "export": lambda s, out: ["export", str(s), str(out), "--side", "train"],
    "preview": lambda s, out: ["preview", str(s), str(out), "--n", "2"],
    "view": lambda s, out: ["view", str(s), "--out", str(out)],
}
NODES: dict[str, tuple[Callable[[Path], Path], str, Callable[[int], bool]]] = {
    "character device": (_char_device, "is a character device", stat.S_ISCHR),
    "fifo": (_fifo, "is a fifo", stat.S_ISFIFO),
}


def _name(command: str) -> str:
    return "out.rrd" if command == "view" else "out.h5" if command.startswith("export") else "out.png"


@pytest.mark.parametrize("node", sorted(NODES))
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_node_is_refused_and_stays(tmp_path: Path, store: Path, command: str, node: str) -> None:
    make, fragment, is_kind = NODES[node]
    out = make(tmp_path / _name(command))
    line = error_line(runner.invoke(app, COMMANDS[command](store, out)))
    assert str(out) in line and fragment in line and "regular file" in line, line
    assert is_kind(os.lstat(out).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]  # nothing else made


@pytest.mark.parametrize("command", ["preview", "view", "export --overwrite"])
def test_a_link_to_a_node_is_refused_and_both_stay(tmp_path: Path, store: Path, command: str) -> None:
    fifo = _fifo(tmp_path / "pipe")
    link = tmp_path / _name(command)
    link.symlink_to(fifo)
    line = error_line(runner.invoke(app, COMMANDS[command](store, link)))
    assert str(link) in line and "is a fifo" in line, line
    assert link.is_symlink() and os.readlink(link) == str(fifo) and stat.S_ISFIFO(os.lstat(fifo).st_mode)


@pytest.mark.parametrize("command", ["preview", "view"])
def test_dev_full_is_refused(tmp_path: Path, store: Path, command: str) -> None:
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full here")
    out = Path("/dev/full")
    if command == "view":  # a recording's name must end in .rrd: a link to the device
        out = tmp_path / "full.rrd"
        out.symlink_to("/dev/full")
    line = error_line(runner.invoke(app, COMMANDS[command](store, out)))
    assert "is a character device" in line, line
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)


@pytest.mark.parametrize("command", ["preview", "view", "export --overwrite"])
def test_a_link_to_a_file_is_written_through(tmp_path: Path, store: Path, command: str) -> None:
    target = tmp_path / "real" / _name(command)
    target.parent.mkdir()
    target.write_bytes(b"old")
    link = tmp_path / _name(command)
    link.symlink_to(target)
    result = runner.invoke(app, COMMANDS[command](store, link))
    assert result.exit_code == 0, result.output
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.stat().st_size > 3 and target.read_bytes() != b"old"
    assert sorted(p.name for p in target.parent.iterdir()) == [target.name]  # no temporary left


@pytest.mark.parametrize("command", ["preview", "export --overwrite"])
def test_a_file_is_replaced_in_one_step(tmp_path: Path, store: Path, command: str) -> None:
    out = tmp_path / _name(command)
    out.write_bytes(b"old")
    (tmp_path / "reader").hardlink_to(out)  # a reader holding the old file
    result = runner.invoke(app, COMMANDS[command](store, out))
    assert result.exit_code == 0, result.output
    assert out.read_bytes() != b"old" and (tmp_path / "reader").read_bytes() == b"old"  # a new file, renamed in


def test_a_failed_write_removes_only_its_own_file(tmp_path: Path, store: Path) -> None:
    with small_disk(tmp_path / "disk", "16k") as disk:
        out = disk / "old.png"
        out.write_bytes(b"old")
        line = error_line(runner.invoke(app, COMMANDS["preview"](store, out)))
        assert line == f"error: {out}: No space left on device", line
        link = disk / "p.png"
        link.symlink_to(out)
        line = error_line(runner.invoke(app, COMMANDS["preview"](store, link)))
        assert "No space left" in line, line
        assert link.is_symlink() and out.read_bytes() == b"old"
        assert sorted(p.name for p in disk.iterdir()) == ["old.png", "p.png"]  # no temporary left
