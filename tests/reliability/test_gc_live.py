"""``depthkit gc`` run while writers write (as a cron job would): it removes only what dead
writers left, every shard a live ingest commits is whole, and a writer whose staging gc took
(it was frozen past its heartbeat's life) fails instead of committing a partial shard."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from depthkit.errors import StagingLostError
from depthkit.samples.ros import write_recording
from depthkit.store import ShardWriter, Source, Store, create_store, open_store
from depthkit.store import format as fmt
from depthkit.store.check import check_store
from depthkit.store.gc import GcReport, gc_store
from depthkit.store.heartbeat import SUFFIX, TTL_S, Heartbeat, scan_heartbeats
from depthkit.store.staging import heartbeat_of
from tests.ingest.ros.helpers import STORE_HW, K, as_units, depth_metres
from tests.reliability.helpers import shard_digests, start_command
from tests.s3server import S3Server, running_s3
from tests.store.test_store import INTR, SHA, _spawn

FRAMES = 140  # three blocks of 64 frames: gc has time to strike between them
H, W = STORE_HW


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    d = tmp_path_factory.mktemp("recordings")
    return [
        write_recording(d / f"r{i}.bag", as_units(depth_metres(FRAMES, seed=i), 0.001), intrinsics=K) for i in range(2)
    ]


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory, recordings: list[Path]) -> Path:
    """The same recordings ingested with no gc running."""
    path = tmp_path_factory.mktemp("reference") / "s.zarr"
    _new_store(path)
    result = CliRunner().invoke(app, ["ingest", "realsense", str(path), *map(str, recordings)])
    assert result.exit_code == 0, result.output
    return path


@pytest.fixture(scope="module")
def s3() -> Iterator[S3Server]:
    with running_s3() as server:
        yield server


def _new_store(path: str | Path, options: dict[str, Any] | None = None) -> Store:
    return create_store(path, height=H, width=W, max_depth_m=10.0, storage_options=options)


def _writer(store: Store, shard_id: str) -> ShardWriter:
    return ShardWriter(
        store, shard_id, source=Source("sim", f"test://{shard_id}", SHA), sequence=shard_id, intrinsics=INTR
    )


def _frozen(store: Store, shard_id: str, frames: int) -> tuple[ShardWriter, list[Heartbeat]]:
    """A writer that wrote `frames` frames and then stopped renewing its heartbeat (dead or frozen)."""
    writer = _writer(store, shard_id)
    for i in range(frames):
        writer.append(np.full((H, W), 1.0 + i / 100, np.float32), timestamp_ns=i)
    writer._flush()
    for f in writer._pending:
        f.result()
    held = writer._heartbeats if writer._staging_path is None else [heartbeat_of(writer._staging_path)]
    beats = [h for h in held if h is not None]
    assert beats
    for heartbeat in beats:
        heartbeat.abandon()
    return writer, beats


def _age_local(store: Path, heartbeat: Heartbeat) -> None:
    stale = time.time() - TTL_S - 1
    os.utime(store / heartbeat.key, (stale, stale))


def _age_remote(store: Store, heartbeat: Heartbeat) -> None:
    """Rewrite the heartbeat as its writer last renewed it, longer than its life ago."""
    import json

    from zarr.core.buffer import cpu
    from zarr.core.sync import sync

    doc = {**heartbeat._info, "beat_at": time.time() - TTL_S - 1}
    sync(store.group.store.set(heartbeat.key, cpu.Buffer.from_bytes(json.dumps(doc).encode())))


def _gc_during(args: list[str], store: str, log: Path, options: dict[str, Any] | None = None) -> list[GcReport]:
    """Run ``depthkit ARGS`` in a child and ``gc --older-than 0s`` in a loop until it ends."""
    proc = start_command(args, log)
    reports = []
    while proc.is_alive() or not reports:
        reports.append(gc_store(store, "0s", storage_options=options))
        time.sleep(0.05)  # a cron job, not a busy loop: the writer's side gets the processor too
    proc.join(timeout=120)
    assert proc.exitcode == 0, log.read_text()
    return reports


def _assert_whole(store: Store, recordings: list[Path], options: dict[str, Any] | None = None) -> None:
    """Every shard committed, passing ``check --deep``, every frame reading back."""
    assert len(store.shard_ids()) == len(recordings)
    for shard in store.shards():
        data = shard.read(["depth", "valid", "timestamp_ns"])
        assert data["depth"].shape == (FRAMES, H, W) and data["timestamp_ns"].shape == (FRAMES,)
        assert data["valid"].any(axis=(1, 2)).all()  # no block lost: every frame has depth
    report = check_store(store.path, deep=True, storage_options=options)
    assert report.ok and len(report.rows) == len(recordings), [r.problems for r in report.rows]


def test_gc_in_a_loop_during_a_local_ingest(tmp_path: Path, recordings: list[Path], reference: Path) -> None:
    path = tmp_path / "s.zarr"
    store = _new_store(path)
    dead, (beat,) = _frozen(store, "dead", 3)  # a writer killed earlier: its heartbeat goes stale
    _age_local(path, beat)
    assert dead._staging_path is not None
    reports = _gc_during(["ingest", "realsense", str(path), *map(str, recordings)], str(path), tmp_path / "log")
    assert any(f"{fmt.STAGING}/{dead._staging_path.name}" in r.removed for r in reports)
    assert any(r.live for r in reports)  # gc saw the ingest at work and left it alone
    after = open_store(path)
    _assert_whole(after, recordings)
    assert shard_digests(path) == shard_digests(reference)
    assert after.stale_staging() == [] and not list((path / fmt.STAGING).glob(f"*{SUFFIX}"))


def test_a_long_writer_outlives_any_age_and_commits(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    store = _new_store(path)
    writer = _writer(store, "slow")
    writer.append(np.full((H, W), 2.0, np.float32), timestamp_ns=0)
    assert writer._staging_path is not None
    old = time.time() - 7200  # started two hours ago, renewing its heartbeat all along
    for p in [writer._staging_path, *writer._staging_path.rglob("*")]:
        os.utime(p, (old, old))
    report = gc_store(path, "1h")
    assert report.live == [f"{fmt.STAGING}/{writer._staging_path.name}"] and report.removed == []
    assert writer.commit() == "slow" and open_store(path).shard("slow").n_frames == 1


def test_a_killed_writer_is_known_at_once_and_collected_by_age(tmp_path: Path) -> None:
    """Its heartbeat names a process of this host that is gone: dead, however recent the beat."""
    path = tmp_path / "s.zarr"
    create_store(path, height=32, width=32)
    proc = _spawn(tmp_path, str(path), "victim", "100000", "0.001")
    assert proc.stdout is not None and proc.stdout.readline().strip() == "midway"
    proc.kill()
    proc.wait()
    (name,) = open_store(path).stale_staging()
    young = gc_store(path, "1h")
    assert young.kept == [f"{fmt.STAGING}/{name}"] and young.live == [] and young.removed == []
    old = gc_store(path, "0s")
    assert old.removed == [f"{fmt.STAGING}/{name}"] and old.live == []
    assert open_store(path).stale_staging() == [] and not list((path / fmt.STAGING).glob(f"*{SUFFIX}"))


def test_a_frozen_local_writer_fails_instead_of_committing(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    store = _new_store(path)
    writer, (beat,) = _frozen(store, "frozen", 70)
    _age_local(path, beat)
    assert writer._staging_path is not None
    report = gc_store(path, "0s")
    assert report.removed == [f"{fmt.STAGING}/{writer._staging_path.name}"]
    writer.append(np.full((H, W), 3.0, np.float32), timestamp_ns=70)  # it wakes and goes on
    with pytest.raises(StagingLostError, match=r"frozen.*removed while it was written"):
        writer.commit()
    after = open_store(path)
    assert after.shard_ids() == [] and after.stale_staging() == []


def test_gc_in_a_loop_during_an_s3_ingest(tmp_path: Path, s3: S3Server, recordings: list[Path]) -> None:
    url = s3.fresh()
    store = _new_store(url, s3.storage_options)
    _dead, (beat,) = _frozen(store, "dead", 3)
    _age_remote(store, beat)
    opts = ["-S", f"endpoint_url={s3.endpoint}", "-S", "key=testing", "-S", "secret=testing"]
    args = ["ingest", "realsense", url, str(recordings[0]), *opts]  # one: S3 on loopback is slower
    reports = _gc_during(args, url, tmp_path / "log", s3.storage_options)
    assert any(f"{fmt.SHARDS}/dead" in r.removed for r in reports)
    after = open_store(url, "r", s3.storage_options)
    _assert_whole(after, recordings[:1], s3.storage_options)
    assert after.unfinished() == [] and scan_heartbeats(after) == []


def test_a_frozen_s3_writer_fails_instead_of_committing(s3: S3Server) -> None:
    url = s3.fresh()
    store = _new_store(url, s3.storage_options)
    writer, (beat,) = _frozen(store, "frozen", 70)
    _age_remote(store, beat)
    report = gc_store(url, "0s", storage_options=s3.storage_options)
    assert report.removed == [f"{fmt.SHARDS}/frozen"]
    with pytest.raises(StagingLostError, match="frozen"):
        writer.commit()
    after = open_store(url, "r", s3.storage_options)
    assert after.shard_ids() == [] and after.unfinished() == [] and scan_heartbeats(after) == []
