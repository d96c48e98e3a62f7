"""``depthkit gc`` on local stores: stale staging folders go once old, younger ones stay."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from depthkit.errors import InputError
from depthkit.store import create_store, open_store
from depthkit.store.gc import gc_store, parse_age
from depthkit.store.heartbeat import TTL_S
from depthkit.store.staging import heartbeat_of
from tests.store.test_store import INTR, SHA, write_shard


def _age(path: Path, seconds: float) -> None:
    when = time.time() - seconds
    for p in [path, *path.rglob("*")]:
        os.utime(p, (when, when), follow_symlinks=False)


def _killed_writer(store_path: Path) -> str:
    """A writer that staged frames and never committed nor cleaned up (as after kill -9)."""
    from depthkit.store import ShardWriter, Source

    store = open_store(store_path, "a")
    writer = ShardWriter(store, "killed", source=Source("sim", "test://k", SHA), sequence="k", intrinsics=INTR)
    for i in range(3):
        writer.append(np.full((36, 64), 1.0, np.float32), timestamp_ns=i)
    writer._flush()
    writer._pool.shutdown(wait=True)
    assert writer._staging_path is not None
    heartbeat = heartbeat_of(writer._staging_path)
    assert heartbeat is not None
    heartbeat.abandon()  # its process died: no one renews it any more
    stale = time.time() - TTL_S - 1
    os.utime(store_path / heartbeat.key, (stale, stale))
    return writer._staging_path.name


def test_gc_removes_old_staging_folders_only(tmp_path: Path, rng: np.random.Generator) -> None:
    path = tmp_path / "s.zarr"
    store = create_store(path, height=36, width=64)
    write_shard(store, "kept", 3, rng)
    old, young = _killed_writer(path), _killed_writer(path)
    _age(path / ".staging" / old, 7200)
    report = gc_store(path, "1h")
    assert report.removed == [f".staging/{old}"] and report.kept == [f".staging/{young}"]
    assert not (path / ".staging" / old).exists() and (path / ".staging" / young).is_dir()
    assert open_store(path).shard_ids() == ["kept"]
    result = CliRunner().invoke(app, ["gc", str(path), "--older-than", "0s"])
    assert result.exit_code == 0 and f"removed .staging/{young}" in result.output, result.output
    assert open_store(path).stale_staging() == [] and open_store(path).shard("kept").n_frames == 3


def test_gc_dry_run_changes_nothing(tmp_path: Path, rng: np.random.Generator) -> None:
    path = tmp_path / "s.zarr"
    write_shard(create_store(path, height=36, width=64), "kept", 3, rng)
    name = _killed_writer(path)
    report = gc_store(path, "0s", dry_run=True)
    assert report.removed == [f".staging/{name}"] and (path / ".staging" / name).is_dir()


@pytest.mark.parametrize("text", ["", "1x", "h", "-1h", "1h 2"])
def test_bad_ages(text: str) -> None:
    with pytest.raises(InputError, match="--older-than"):
        parse_age(text)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("99999999999999999999d", "longer than 36500 days"),
        ("9" * 400, "longer than 36500 days"),  # beyond a float: inf
        ("36501d", "longer than 36500 days"),
        ("1h1h", "each unit at most once"),
        ("nan", "expected an age"),
        ("inf", "expected an age"),
    ],
)
def test_absurd_ages_are_one_line(tmp_path: Path, text: str, fragment: str) -> None:
    path = tmp_path / "s.zarr"
    create_store(path, height=36, width=64)
    result = CliRunner().invoke(app, ["gc", str(path), "--older-than", text])
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 2 and len(lines) == 1 and "Traceback" not in result.output, result.output
    assert lines[0].startswith("error: --older-than") and fragment in lines[0] and len(lines[0]) < 120, lines[0]


def test_ages() -> None:
    assert [parse_age(t).total_seconds() for t in ("0s", "15m", "1h30m", "2d", "1w", "1.5h", "36500d")] == [
        0, 900, 5400, 172800, 604800, 5400, 36500 * 86400,
    ]  # fmt: skip
