"""Rebuilding a datapoint set commits as a shard does: a kill between its renames loses nothing."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from cli.main import app
from depthkit.episodes.build import build_datapoints, load_datapoints
from depthkit.store import create_store, open_store
from tests.episodes.helpers import write_episodes

ROOT = Path(__file__).resolve().parents[2]

# dies right after the old set left datapoints/default, before the new one moves in
REBUILD_KILLED = textwrap.dedent(
    """
    import os, signal, sys
    from depthkit.episodes.build import build_datapoints
    from depthkit.store import open_store
    real = os.rename
    def rename(src, dst):
        real(src, dst)
        if str(src).rstrip("/").endswith("datapoints/default"):
            os.kill(os.getpid(), signal.SIGKILL)
    os.rename = rename
    build_datapoints(open_store(sys.argv[1], "a"), flip=True)
    """
)


def episode_store(path: Path) -> Path:
    """One episode shard of three short episodes, as `episodes collect` lays them out."""
    write_episodes(create_store(path, height=16, width=16), 0, [12, 13, 14], horizon=5, rng=np.random.default_rng(0))
    return path


def rebuild_killed(path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, "-c", REBUILD_KILLED, str(path)], capture_output=True, text=True, env=env, timeout=120
    )
    assert proc.returncode == -9, proc.stderr


def test_rebuild_killed_between_renames_keeps_the_old_set(tmp_path: Path) -> None:
    path = episode_store(tmp_path / "e.zarr")
    old = build_datapoints(open_store(path, "a"))
    rebuild_killed(path)
    r = CliRunner().invoke(app, ["check", str(path)])
    assert r.exit_code == 1 and "datapoints/default is missing" in r.output, r.output
    r = CliRunner().invoke(app, ["check", str(path), "--repair"])
    assert r.exit_code == 0 and "reinstated default" in r.output, r.output
    got, attrs = load_datapoints(open_store(path))
    assert attrs["flip"] is False
    np.testing.assert_array_equal(got.actions, old.actions)
    # and rebuilding works again, replacing the reinstated set
    new = build_datapoints(open_store(path, "a"), flip=True)
    assert len(new) > len(old) and load_datapoints(open_store(path))[1]["flip"] is True
    assert open_store(path).parked() == []


def test_next_writable_open_reinstates_a_set_of_a_killed_rebuild(tmp_path: Path) -> None:
    path = episode_store(tmp_path / "e.zarr")
    old = build_datapoints(open_store(path, "a"))
    rebuild_killed(path)
    got, _ = load_datapoints(open_store(path, "a"))
    np.testing.assert_array_equal(got.state, old.state)
