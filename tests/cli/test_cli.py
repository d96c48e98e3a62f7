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


def test_demo_runs_every_stage_and_writes_pictures(tmp_path: Path) -> None:
    from depthkit.demo import DemoSize, run_demo

    tiny = DemoSize(
        recording_frames=6,
        nyu_frames=3,
        sim_worlds=2,
        sim_frames=8,
        sevae_epochs=1,
        episodes=2,
        episode_timeout_s=4.0,
        cpn_epochs=1,
        nav_distance_m=3.0,
    )
    lines: list[str] = []
    made = run_demo(tmp_path / "demo", say=lines.append, size=tiny)
    assert {"preview", "export", "recon", "episode", "cpn", "nav"} <= set(made)
    for key in ("preview", "episode"):
        img = cv2.imread(str(made[key]))
        assert img is not None and img.shape[0] > 100 and img.std() > 10
    assert (made["recon"] / "recon.md").is_file() and (made["nav"] / "table.md").is_file()
    assert any("results in" in line for line in lines)
    r = runner.invoke(app, ["info", str(tmp_path / "demo" / "store.zarr"), "--json"])
    assert {"realsense", "nyu", "sim"} <= set(json.loads(r.output)["kinds"])
    again = run_demo(tmp_path / "demo", say=lines.append, size=tiny)  # runs again over its own folder
    assert again.keys() == made.keys()
