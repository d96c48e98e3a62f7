"""Write paths that a kill -9 or a concurrent writer cannot leave half done."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from cli.main import app
from depthkit.store import create_store, open_store
from depthkit.store.check import check_store
from depthkit.store.summary import summarize
from tests.store.test_store import write_shard

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[2]

REPLACE_KILLED = textwrap.dedent(
    """
    import os, signal, sys
    import numpy as np
    from depthkit.geometry import Intrinsics
    from depthkit.store import ShardWriter, Source, open_store
    real = os.rename
    def rename(src, dst):
        real(src, dst)
        if ".replaced." in str(dst):  # the old shard is parked: die before the new one moves in
            os.kill(os.getpid(), signal.SIGKILL)
    os.rename = rename
    store = open_store(sys.argv[1], "a")
    with ShardWriter(store, "a", source=Source("sim", "x", "cd" * 32), sequence="a",
                     intrinsics=Intrinsics(10, 10, 4, 4), replace=True) as w:
        for i in range(5):
            w.append(np.full((16, 16), 3.0, np.float32), timestamp_ns=i)
        w.commit()
    """
)


def _run(script: str, *args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-c", script, *args], capture_output=True, text=True, env=env, timeout=120, check=False
    )


def _killed_replace(tmp_path: Path, rng: np.random.Generator) -> tuple[Path, np.ndarray]:
    path = tmp_path / "s.zarr"
    store = create_store(path, height=16, width=16)
    write_shard(store, "a", 2, rng, color=False)
    write_shard(store, "b", 1, rng, color=False)
    old = store.shard("a").read(["depth"])["depth"]
    proc = _run(REPLACE_KILLED, str(path))
    assert proc.returncode == -9, proc.stderr
    return path, old


def test_replace_killed_between_renames_is_reported_and_repaired(tmp_path: Path, rng) -> None:
    path, old = _killed_replace(tmp_path, rng)
    ro = open_store(path)
    assert ro.shard_ids() == ["b"]  # read-only opens change nothing
    assert summarize(ro)["parked"] == [{"shard": "shards/a", "state": "missing"}]
    stale = summarize(ro)["stale_staging"]  # the new copy the killed writer staged, not the parked one
    assert len(stale) == 1 and ".replaced." not in stale[0]
    r = runner.invoke(app, ["info", str(path)])
    assert r.exit_code == 0 and "shards/a is missing" in r.output and "reinstates it" in r.output
    assert "1 unfinished shard(s) in .staging" in r.output  # the parked copy is not among them
    r = runner.invoke(app, ["check", str(path)])
    assert r.exit_code == 1 and "parked by a killed --replace" in r.output
    r = runner.invoke(app, ["check", str(path), "--repair"])
    assert r.exit_code == 0, r.output
    assert "reinstated a" in r.output
    store = open_store(path)
    assert store.shard_ids() == ["a", "b"] and store.parked() == []
    np.testing.assert_array_equal(store.shard("a").read(["depth"])["depth"], old)


def test_next_writable_open_reinstates_the_parked_shard(tmp_path: Path, rng) -> None:
    path, old = _killed_replace(tmp_path, rng)
    store = open_store(path, "a")
    assert store.shard_ids() == ["a", "b"]
    np.testing.assert_array_equal(store.shard("a").read(["depth"])["depth"], old)
    write_shard(store, "a", 3, rng, color=False, replace=True)  # and replacing works again
    assert open_store(path).shard("a").n_frames == 3 and store.parked() == []


def test_parked_copy_of_a_live_writer_is_left_alone(tmp_path: Path, rng) -> None:
    from depthkit.store.store import park_name, recover_parked

    path = tmp_path / "s.zarr"
    store = create_store(path, height=8, width=8)
    write_shard(store, "a", 1, rng, color=False)
    parked = path / ".staging" / park_name("a", "shards")  # this process: alive, between its renames
    os.rename(path / "shards" / "a", parked)
    assert recover_parked(path) == ([], [])
    assert parked.is_dir() and open_store(path, "a").shard_ids() == []
    assert check_store(path).ok  # a replace in progress is not damage
    os.rename(parked, path / "shards" / "a")


CREATE_AND_WRITE = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    import numpy as np
    from depthkit.geometry import Intrinsics
    from depthkit.store import ShardWriter, Source, create_store
    path, name, go = sys.argv[1], sys.argv[2], Path(sys.argv[3])
    while not go.exists():
        time.sleep(0.001)
    store = create_store(path, height=16, width=16, exist_ok=True)
    if name == "fails":
        raise SystemExit("failed after creating")
    with ShardWriter(store, name, source=Source("sim", name, "cd" * 32), sequence=name,
                     intrinsics=Intrinsics(10, 10, 4, 4)) as w:
        for i in range(3):
            w.append(np.full((16, 16), 2.0, np.float32), timestamp_ns=i)
        w.commit()
    """
)


def test_processes_creating_one_new_store_and_one_failing(tmp_path: Path) -> None:
    for trial in range(3):
        path = tmp_path / f"new-{trial}.zarr"
        go = tmp_path / f"go-{trial}"
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        names = ["one", "fails", "two", "three"]
        procs = [
            subprocess.Popen(
                [sys.executable, "-c", CREATE_AND_WRITE, str(path), n, str(go)], env=env, stderr=subprocess.PIPE
            )
            for n in names
        ]
        time.sleep(1.5)  # let every interpreter start and wait at the barrier
        go.touch()
        codes = [p.wait(timeout=120) for p in procs]
        assert codes == [0, 1, 0, 0]
        store = open_store(path)
        assert store.shard_ids() == ["one", "three", "two"]
        assert check_store(path, deep=True).ok
        assert not [p for p in tmp_path.iterdir() if ".creating." in p.name]  # temporary roots removed


def test_create_refuses_files_and_nonempty_folders(tmp_path: Path) -> None:
    import pytest

    from depthkit.errors import StoreError

    (tmp_path / "file").write_text("x")
    with pytest.raises(StoreError, match="not a folder"):
        create_store(tmp_path / "file")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(StoreError, match="not empty"):
        create_store(tmp_path / "full", exist_ok=True)
    (tmp_path / "empty").mkdir()
    assert create_store(tmp_path / "empty").shard_ids() == []
    assert (tmp_path / "full" / "x").read_text() == "x"


def test_a_new_store_appears_with_its_first_shard(tmp_path: Path, rng) -> None:
    path = tmp_path / "lazy.zarr"
    first = create_store(path, height=8, width=8, exist_ok=True)
    second = create_store(path, height=8, width=8, exist_ok=True)  # another run, before either commits
    assert not path.exists() and first.shard_ids() == []
    write_shard(second, "b", 1, rng, color=False)
    write_shard(first, "a", 2, rng, color=False)  # finds the store the other made and commits into it
    assert open_store(path).shard_ids() == ["a", "b"]
    assert not first.discard_if_unused()  # it did not create it


def test_discard_if_unused_spares_a_store_in_use(tmp_path: Path, rng) -> None:
    from depthkit.geometry import Intrinsics
    from depthkit.store import ShardWriter, Source

    path = tmp_path / "d.zarr"
    store = create_store(path, height=8, width=8)
    writer = ShardWriter(
        open_store(path, "a"),
        "x",
        source=Source("sim", "x", "ab" * 32),
        sequence="x",
        intrinsics=Intrinsics(8, 8, 4, 4),
    )  # another writer has begun
    assert not store.discard_if_unused() and (path / "zarr.json").is_file()
    writer.abort()
    write_shard(store, "a", 1, rng, color=False)
    assert not store.discard_if_unused()
    store.remove_shard("a")
    assert store.discard_if_unused() and not path.exists()
    assert not [p for p in tmp_path.iterdir() if ".removing." in p.name]
