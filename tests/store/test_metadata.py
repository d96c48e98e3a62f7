"""``depthkit info`` reads local stores from their metadata files: the same answers as zarr, without zarr."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zarr
from typer.testing import CliRunner

from cli.main import app
from depthkit.episodes.build import build_datapoints
from depthkit.geometry import Intrinsics
from depthkit.ingest.ros import ingest_recording
from depthkit.samples.ros import write_recording
from depthkit.store import ShardWriter, Source, create_store, open_store
from depthkit.store import format as fmt
from depthkit.store.metadata import Unrecognized, open_local_metadata
from depthkit.store.summary import summarize, summarize_store
from tests.episodes.helpers import write_episodes
from tests.store.test_gc import _killed_writer
from tests.store.test_migrate import make_v1_store
from tests.store.test_store import write_shard

ROOT = Path(__file__).resolve().parents[2]
runner = CliRunner()


def _outcome(read: Callable[[], dict[str, Any]]) -> tuple[str, str]:
    """What ``depthkit info --json`` would print of a summary, or the error it would report."""
    try:
        return "ok", json.dumps(read(), indent=2)
    except Exception as exc:
        return type(exc).__name__, str(exc)


def _through_zarr(path: Path) -> tuple[str, str]:
    return _outcome(lambda: summarize(open_store(str(path))))


def _same_without_zarr(path: Path) -> tuple[str, str]:
    """Both readers agree on `path`, and the metadata reader needed no help from zarr."""
    fast = _outcome(lambda: summarize(open_local_metadata(str(path))))
    assert fast == _through_zarr(path)
    assert fast[0] != Unrecognized.__name__
    return fast


def _dead_pid() -> int:
    out = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(out.stdout)


def _shard(store: Any, shard_id: str, kind: str, n: int, *, thin: bool) -> None:
    h, w = store.meta.height, store.meta.width
    with ShardWriter(
        store,
        shard_id,
        source=Source(kind, f"test://{shard_id}", "cd" * 32),
        sequence=shard_id,
        intrinsics=Intrinsics(50.0, 50.0, w / 2, h / 2),
    ) as writer:
        for i in range(n):
            writer.append(np.full((h, w), 1.0 + i / 100, np.float32), timestamp_ns=i)
            writer.add_object(i, 1, pixels=3, width_m=0.01, thin=thin and i % 2 == 0, label="wire é")
        writer.commit()


@pytest.fixture
def full_store(tmp_path: Path, rng: np.random.Generator) -> Path:
    """Shards of several kinds (colour or not, over one zarr shard, unlabeled, no objects), episodes,
    datapoints, latents, a stale staging folder, a missing and an obsolete parked shard."""
    path = tmp_path / "full.zarr"
    store = create_store(path, height=36, width=64)
    write_shard(store, "sim-a", 70, rng)
    write_shard(store, "sim-b", 2, rng, color=False)
    _shard(store, "rs-1", "realsense", 5, thin=True)
    _shard(store, "nyu-1", "nyu", 3, thin=False)
    frames = [np.full((48, 64), 1500, np.uint16)] * 2
    ingest_recording(store, write_recording(tmp_path / "r.bag", frames, intrinsics=(40.0, 40.0, 31.5, 23.5)))
    write_episodes(store, 0, [4, 5, 3], horizon=2, rng=rng)
    build_datapoints(open_store(path, "a"), name="dp")
    group = zarr.open_group(str(path / fmt.SHARDS / "sim-b"), mode="r+")
    group.create_array(fmt.LATENT_MU, shape=(2, 8), dtype="float32")[:] = rng.normal(size=(2, 8))
    _killed_writer(path)
    pid = _dead_pid()
    shutil.copytree(path / fmt.SHARDS / "rs-1", path / fmt.STAGING / f"rs-1.replaced.shards.{pid}.{'a' * 12}")
    (path / fmt.SHARDS / "nyu-1").rename(path / fmt.STAGING / f"nyu-1.replaced.shards.{pid}.{'b' * 12}")
    return path


def test_fresh_store(tmp_path: Path) -> None:
    create_store(tmp_path / "s.zarr", height=27, width=48)
    status, out = _same_without_zarr(tmp_path / "s.zarr")
    assert status == "ok" and json.loads(out)["compression_ratio"] is None


def test_store_with_everything(full_store: Path) -> None:
    status, out = _same_without_zarr(full_store)
    summary = json.loads(out)
    assert status == "ok" and set(summary["kinds"]) == {"sim", "realsense", "ros"}
    assert summary["labeled_frames"] == 70 + 2 + 3 and len(summary["stale_staging"]) == 1
    assert sorted(p["state"] for p in summary["parked"]) == ["missing", "obsolete"]
    r = runner.invoke(app, ["info", str(full_store)])
    assert r.exit_code == 0 and "shards/nyu-1 is missing" in r.output and "1 unfinished shard(s)" in r.output


def test_cli_prints_what_it_printed_through_zarr(full_store: Path) -> None:
    r = runner.invoke(app, ["info", str(full_store), "--json"])
    assert r.exit_code == 0 and r.output == json.dumps(summarize(open_store(str(full_store))), indent=2) + "\n"
    assert json.loads(r.output)["shards"] == 4


def test_bad_stores_fail_alike(tmp_path: Path, rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch) -> None:
    make_v1_store(tmp_path / "v1.zarr", rng, monkeypatch)
    (tmp_path / "empty").mkdir()
    zarr.open_group(str(tmp_path / "plain"), mode="w")
    for name, change in (("newer", {"version": 99}), ("bad-root", {"height": -4})):
        create_store(tmp_path / name)
        g = zarr.open_group(str(tmp_path / name), mode="r+")
        g.attrs["depthkit"] = dict(g.attrs["depthkit"]) | change
    create_store(tmp_path / "bad-shard.zarr", height=8, width=8)
    write_shard(open_store(tmp_path / "bad-shard.zarr", "a"), "a", 2, rng)
    g = zarr.open_group(str(tmp_path / "bad-shard.zarr" / "shards" / "a"), mode="r+")
    g.attrs["depthkit"] = dict(g.attrs["depthkit"]) | {"n_frames": -1}
    create_store(tmp_path / "damaged.zarr", height=8, width=8)
    write_shard(open_store(tmp_path / "damaged.zarr", "a"), "a", 2, rng)
    chunk = tmp_path / "damaged.zarr" / "shards" / "a" / "objects" / "thin" / "c" / "0"
    chunk.write_bytes(bytes([chunk.read_bytes()[0] ^ 0xFF]) + chunk.read_bytes()[1:])
    expected = {
        "v1.zarr": "needs migration",
        "missing": "no such store",
        "empty": "not a depthkit store (no zarr.json)",
        "plain": "not a depthkit store",
        "newer": "is newer than this depthkit reads",
        "bad-root": "invalid height",
        "bad-shard.zarr": "invalid n_frames",
        "damaged.zarr": "shards/a/objects/thin: frame 0 is damaged (CRC32C mismatch)",
    }
    for name, message in expected.items():
        status, out = _same_without_zarr(tmp_path / name)
        assert status != "ok" and message in out, (name, out)
        r = runner.invoke(app, ["info", str(tmp_path / name)])
        assert r.exit_code == 2 and r.output == f"error: {out}\n", (name, r.output)


def test_what_the_reader_does_not_know_is_read_through_zarr(tmp_path: Path, rng: np.random.Generator) -> None:
    path = tmp_path / "s.zarr"
    write_shard(create_store(path, height=8, width=8), "a", 2, rng)
    (path / "shards" / "notes").mkdir()  # foreign folders are no shards to either reader
    (path / "shards" / "README").write_text("not zarr")
    _same_without_zarr(path)
    (path / "shards" / "broken").mkdir()
    (path / "shards" / "broken" / "zarr.json").write_text("{not json")
    with pytest.raises(Unrecognized):
        summarize(open_local_metadata(str(path)))
    assert _outcome(lambda: summarize_store(str(path))) == _through_zarr(path)


def test_info_on_a_local_store_imports_no_zarr(tmp_path: Path, rng: np.random.Generator) -> None:
    path = tmp_path / "s.zarr"
    write_shard(create_store(path, height=8, width=8), "a", 3, rng)
    driver = textwrap.dedent(
        f"""
        import sys
        from cli.main import app
        try:
            app(["info", {str(path)!r}, "--json"])
        except SystemExit as exc:
            assert exc.code in (0, None), exc.code
        heavy = ("zarr", "numcodecs", "numpy", "torch", "scipy")
        print(" ".join(m for m in heavy if m in sys.modules), file=sys.stderr)
        """
    )
    out = subprocess.run([sys.executable, "-c", driver], cwd=ROOT, capture_output=True, text=True, check=True)
    assert json.loads(out.stdout)["labeled_frames"] == 3
    assert out.stderr.split() == [], f"imported by depthkit info: {out.stderr.strip()}"
