"""An indexed MCAP file with a damaged chunk, of either profile: that chunk is left out, noted
with the times its index gives, and every other message is read."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from depthkit.ingest.ros import IngestOptions, ingest_recording
from depthkit.ingest.ros.reader import open_recording
from depthkit.samples.ros import write_recording
from tests.ingest.ros.helpers import damage_mcap_chunk, small_store

N = 16


def _recording(tmp: Path, storage: str) -> Path:
    """16 depth and colour pairs of 240x320: several chunks at rosbags' 1 MiB and at 400 kB."""
    rng = np.random.default_rng(0)
    depth = [rng.integers(400, 8000, (240, 320), dtype=np.uint16) for _ in range(N)]
    color = [np.full((240, 320, 3), 10 * i, np.uint8) for i in range(N)]
    return write_recording(
        tmp / ("r.mcap" if storage == "mcap-ros1" else "r"),
        depth,
        storage=storage,  # type: ignore[arg-type]
        intrinsics=(200.0, 200.0, 159.5, 119.5),
        color=color,
        color_offset_ns=3_000_000,
        chunk_bytes=400_000,
    )


def _images(rec) -> list[str]:  # type: ignore[no-untyped-def]
    return sorted(t for t in rec.topics if "image" in t)


# the first record's header (parses as nothing), and (zstd, ROS1 profile) the compressed middle
@pytest.mark.parametrize(
    ("storage", "at"), [("mcap", 0), ("mcap-ros1", 0), ("mcap-ros1", 5000)], ids=["ros2", "ros1", "ros1-zstd-body"]
)
def test_a_damaged_chunk_is_left_out_and_every_other_message_read(tmp_path: Path, storage: str, at: int) -> None:
    path = _recording(tmp_path, storage)
    with open_recording(path) as rec:
        before = [(t, ns, bytes(raw)) for t, ns, raw in rec.messages(_images(rec))]
        assert len(before) == 2 * N and not rec.damaged
    chunk = damage_mcap_chunk(path, 1, at)
    with open_recording(path) as rec:
        heads = [(t, ns, bytes(raw)) for t, ns, raw in rec.heads(_images(rec))]
        after = [(t, ns, bytes(raw)) for t, ns, raw in rec.messages(_images(rec))]
        (damaged,) = rec.damaged  # noted once, though read twice
    lost = {(t, ns) for t, times in damaged.lost.items() for ns in times}
    assert lost and damaged.start_ns == chunk.message_start_time and damaged.end_ns == chunk.message_end_time
    assert sum(damaged.held.values()) == len(lost) and damaged.why
    kept = [m for m in before if (m[0], m[1]) not in lost]
    assert len(kept) < len(before) and after == kept
    assert heads == [(t, ns, raw[: len(heads[0][2])]) for t, ns, raw in kept]


@pytest.mark.parametrize("storage", ["mcap", "mcap-ros1"])
def test_ingest_keeps_the_frames_outside_a_damaged_chunk(tmp_path: Path, storage: str) -> None:
    path = _recording(tmp_path, storage)
    damage_mcap_chunk(path, 1)
    with open_recording(path) as rec:
        list(rec.heads(_images(rec)))
        (damaged,) = rec.damaged
    lost_depth = [ns for topic, times in damaged.lost.items() if "depth" in topic for ns in times]
    assert lost_depth
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, path, IngestOptions())
    assert result.n_frames == N - len(lost_depth) > 0
    assert "damaged chunk left out" in result.message
    shard = store.shard(result.shard_id)
    (span,) = shard.extra["skipped_spans"]
    assert span["start_ns"] == damaged.start_ns
    assert shard.extra.get("skipped", []) == sorted(lost_depth)
    stamps = set(shard.read(["timestamp_ns"])["timestamp_ns"].tolist())
    assert not stamps & set(lost_depth)


def test_a_damaged_chunk_with_bad_frames_fail_is_one_line_and_the_store_unchanged(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from cli.main import app
    from tests.conftest import tree_digest

    path = _recording(tmp_path, "mcap")
    damage_mcap_chunk(path, 1)
    store = tmp_path / "s.zarr"
    small_store(store)
    before = tree_digest(store)
    runner = CliRunner()
    failed = runner.invoke(app, ["ingest", "realsense", str(store), str(path), "--bad-frames", "fail"])
    lines = [line for line in failed.output.splitlines() if line.startswith("error:")]
    assert failed.exit_code == 2 and len(lines) == 1 and "Traceback" not in failed.output, failed.output
    assert f"{path}: damaged chunk at " in lines[0] and "records do not parse" in lines[0]
    assert tree_digest(store) == before
    done = runner.invoke(app, ["ingest", "realsense", str(store), str(path)])
    assert done.exit_code == 0 and "damaged chunk left out" in done.output, done.output


def _drop_summary(path: Path) -> None:
    """Cut an MCAP file where its summary starts (the footer says where): as a recorder's power loss
    after its last chunk leaves it."""
    data = path.read_bytes()
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 20)
    path.write_bytes(data[:summary_start])


def test_a_cut_mcap_with_a_damaged_chunk_keeps_the_chunks_after_it(tmp_path: Path) -> None:
    """--recover walks the records: the damaged chunk is left out with what its message index
    records list, as the indexed reader leaves it out, and the walk goes on past it."""
    path = _recording(tmp_path, "mcap-ros1")
    with open_recording(path) as rec:
        before = [(t, ns) for t, ns, _ in rec.messages(_images(rec))]
    chunk = damage_mcap_chunk(path, 1)
    with open_recording(path) as rec:
        indexed = [(t, ns) for t, ns, _ in rec.messages(_images(rec))]
        (by_index,) = rec.damaged
    _drop_summary(path)
    with open_recording(path, recover=True) as rec:
        assert rec.recovered
        walked = [(t, ns) for t, ns, _ in rec.messages(_images(rec))]
        (damaged,) = rec.damaged
    assert damaged.lost == by_index.lost and damaged.held == by_index.held
    assert (damaged.start_ns, damaged.end_ns) == (chunk.message_start_time, chunk.message_end_time)
    assert damaged.span() == by_index.span() and "does not decompress" in damaged.why
    assert walked == indexed and len(walked) < len(before) and walked[-1] == before[-1]
