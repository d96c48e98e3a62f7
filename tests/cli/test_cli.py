from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
from PIL import Image
from typer.main import get_command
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
    titles = {key: Image.open(made[key]).text["Title"] for key in ("preview", "episode")}
    assert titles["preview"].startswith("depthkit preview of") and " episode 0: " in titles["episode"]
    with Image.open(made["recon"] / "recon.png") as im:  # input, FFT, seVAE, vanilla VAE
        assert im.size[0] == 4 * 250 + 150
        assert "trains each model for 1 epoch only, so blurry reconstructions are expected" in im.text["Description"]
    (flight,) = (made["nav"] / "runs").glob("*.png")
    assert Image.open(flight).text["Title"].startswith("seVAE-CPN, sparse course, run 0: ")
    assert (made["recon"] / "recon.md").is_file() and (made["nav"] / "table.md").is_file()
    assert any("results in" in line for line in lines)
    r = runner.invoke(app, ["info", str(tmp_path / "demo" / "store.zarr"), "--json"])
    assert {"realsense", "nyu", "sim"} <= set(json.loads(r.output)["kinds"])
    again = run_demo(tmp_path / "demo", say=lines.append, size=tiny)  # runs again over its own folder
    assert again.keys() == made.keys()


def _leaf_commands(command: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    if hasattr(command, "commands"):
        for name, sub in command.commands.items():
            yield from _leaf_commands(sub, (*path, name))
    else:
        yield path, command


def test_help_at_80_columns_names_every_option_whole_and_arguments_as_the_readme() -> None:
    commands = list(_leaf_commands(get_command(app)))
    assert len(commands) > 20
    for path, command in commands:
        r = runner.invoke(app, [*path, "--help"], env={"COLUMNS": "80"})
        assert r.exit_code == 0, (path, r.output)
        usage = r.output.split("\n\n")[0]
        for param in command.params:
            if param.param_type_name == "option":
                for opt in (*param.opts, *param.secondary_opts):
                    assert re.search(rf"(?<![\w-]){re.escape(opt)}(?![\w-])", r.output), (path, opt, r.output)
            else:
                assert re.search(rf"\b{param.name.upper()}\b", usage), (path, usage)
        assert "<bool>" not in r.output and "…" not in r.output and "{" not in usage, (path, r.output)


def test_a_reader_that_closes_the_pipe_early_is_no_error(tmp_path: Path) -> None:
    """`depthkit info STORE | head -1`: the output after the first line goes nowhere, quietly."""
    import os
    import subprocess
    import sys

    store = tmp_path / "s.zarr"
    assert runner.invoke(app, ["init", str(store), "--height", "54", "--width", "96"]).exit_code == 0
    read, write = os.pipe()
    os.close(read)  # the reader is gone before the first byte
    proc = subprocess.run(
        [sys.executable, "-m", "depthkit", "info", str(store)], stdout=write, stderr=subprocess.PIPE, text=True
    )
    os.close(write)
    assert proc.returncode == 0, proc.stderr
    assert "error" not in proc.stderr.lower() and "Traceback" not in proc.stderr
