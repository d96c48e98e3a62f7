from __future__ import annotations

import json
from pathlib import Path

import cv2
from typer.testing import CliRunner

from cli.main import app

runner = CliRunner()


def test_init_info_preview(tmp_path: Path) -> None:
    store = tmp_path / "s.zarr"
    r = runner.invoke(app, ["init", str(store), "--height", "54", "--width", "96"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["info", str(store), "--json"])
    assert r.exit_code == 0 and json.loads(r.output)["height"] == 54


def test_user_errors_exit_2_with_one_line(tmp_path: Path) -> None:
    for args in (["info", str(tmp_path / "nope")], ["preview", str(tmp_path / "nope"), str(tmp_path / "x.png")]):
        r = runner.invoke(app, args)
        assert r.exit_code == 2
        lines = [line for line in r.output.splitlines() if line.strip()]
        assert len(lines) == 1 and str(tmp_path / "nope") in lines[0] and "Traceback" not in r.output
    r = runner.invoke(app, ["init", str(tmp_path / "s"), "--height", "0"])
    assert r.exit_code == 2
    r = runner.invoke(app, ["info"])  # missing argument: typer's usage error
    assert r.exit_code == 2


def test_demo_makes_store_and_pictures(tmp_path: Path) -> None:
    r = runner.invoke(app, ["demo", str(tmp_path / "demo")])
    assert r.exit_code == 0, r.output
    assert "preview:" in r.output
    img = cv2.imread(str(tmp_path / "demo" / "preview.png"))
    assert img is not None and img.shape[0] > 100 and img.std() > 10
    r = runner.invoke(app, ["info", str(tmp_path / "demo" / "store.zarr"), "--json"])
    assert json.loads(r.output)["frames"] > 0
