from __future__ import annotations

import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from depthkit.view import read_rrd

from ..conftest import tree_digest

runner = CliRunner()


def one_line_error(result, needle: str) -> None:  # type: ignore[no-untyped-def]
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 2 and len(lines) == 1 and needle in lines[0] and "Traceback" not in result.output


def test_view_writes_the_file_and_says_how_to_open_it(view_store_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "v.rrd"
    before = tree_digest(view_store_path)
    result = runner.invoke(app, ["view", str(view_store_path), "--shards", "sim", "--frames", "1:3", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert f"rerun {out}" in result.output
    assert read_rrd(out, "frame").rows("/shards/sim/camera/depth", "DepthImage:buffer") == [1, 2]
    assert tree_digest(view_store_path) == before  # reading never changes the store


def test_bad_input_is_one_line_and_writes_nothing(view_store_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "v.rrd"
    one_line_error(runner.invoke(app, ["view", str(tmp_path / "none.zarr"), "--out", str(out)]), "no such store")
    one_line_error(runner.invoke(app, ["view", str(view_store_path), "--out", str(out), "--shards", "x"]), "no shard")
    one_line_error(runner.invoke(app, ["view", str(view_store_path), "--out", str(out), "--frames", "1:b"]), "--frames")
    bad_folder = tmp_path / "no" / "v.rrd"
    one_line_error(runner.invoke(app, ["view", str(view_store_path), "--out", str(bad_folder)]), "does not exist")
    assert not out.exists()


def test_without_the_extra_the_error_names_it(
    view_store_path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun raises ImportError, as when not installed
    result = runner.invoke(app, ["view", str(view_store_path), "--out", str(tmp_path / "v.rrd")])
    one_line_error(result, "pip install depthkit[view]")
    result = runner.invoke(app, ["eval", "nav", "--cpn", "oracle", "--rrd", str(tmp_path / "n.rrd"), "--runs", "1"])
    one_line_error(result, "pip install depthkit[view]")
    assert not (tmp_path / "n.rrd").exists()
