"""`Recording.heads`: the planning pass's message heads, read in place where the container allows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from depthkit.ingest.ros import IngestOptions, ingest_recording
from depthkit.ingest.ros.reader import _RosbagsRecording, open_recording
from depthkit.ingest.ros.stream import HEAD_BYTES
from depthkit.samples.ros import write_recording
from tests.conftest import REAL_BAG, needs_real_bag
from tests.ingest.ros.helpers import (
    PERIOD,
    START,
    K,
    as_units,
    colours,
    damage_chunk,
    depth_metres,
    expected_depth,
    small_store,
)


def _recording(tmp: Path, storage: str, compression: str) -> Path:
    return write_recording(
        tmp / (f"r-{compression}.bag" if storage == "ros1" else f"r-{storage}"),
        as_units(depth_metres(12), 0.001),
        storage=storage,  # type: ignore[arg-type]
        intrinsics=K,
        color=colours(12),
        color_offset_ns=3_000_000,
        compression=compression,  # type: ignore[arg-type]
        chunk_bytes=30_000,
    )


@pytest.mark.parametrize(
    ("storage", "compression"),
    [("ros1", "none"), ("ros1", "bz2"), ("ros1", "lz4"), ("sqlite3", "none"), ("mcap", "none")],
)
def test_heads_are_the_first_bytes_of_every_message_in_order(tmp_path: Path, storage: str, compression: str) -> None:
    path = _recording(tmp_path, storage, compression)
    with open_recording(path) as rec:
        topics = [t for t in rec.topics if "image" in t]
        assert len(topics) == 2
        whole = [(t, ns, bytes(raw[:HEAD_BYTES])) for t, ns, raw in rec.messages(topics)]
        heads = [(t, ns, bytes(raw)) for t, ns, raw in rec.heads(topics)]
    assert len(whole) == 24 and heads == whole


def test_an_uncompressed_ros1_bag_is_read_in_place(tmp_path: Path) -> None:
    """The in-place path reads a few bytes per message: far fewer than the recording holds."""
    path = _recording(tmp_path, "ros1", "none")
    with open_recording(path) as rec:
        assert isinstance(rec, _RosbagsRecording)
        bio = rec._readers[0].readers[0].bio  # type: ignore[attr-defined]
        reads: list[int] = []
        real_read = bio.read
        bio.read = lambda n=-1: (reads.append(n), real_read(n))[1]  # count what the heads pass asks for
        heads = list(rec.heads([t for t in rec.topics if "image" in t]))
        bio.read = real_read
    assert len(heads) == 24
    assert 0 < sum(reads) < 24 * 512 < path.stat().st_size // 10


@needs_real_bag
def test_heads_of_the_real_recording_match_its_messages() -> None:
    with open_recording(REAL_BAG) as rec:
        topics = [t for t, info in rec.topics.items() if info.msgtype.endswith("Image")]
        whole = [(t, ns, bytes(raw[:HEAD_BYTES])) for t, ns, raw in rec.messages(topics)]
        heads = [(t, ns, bytes(raw)) for t, ns, raw in rec.heads(topics)]
    assert whole and heads == whole


def test_ingest_pairs_colour_the_same_through_heads(tmp_path: Path) -> None:
    """Colour pairing rests on the head stamps: every frame finds its partner 3 ms away."""
    path = _recording(tmp_path, "ros1", "none")
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, path, IngestOptions())
    shard = store.shard(result.shard_id)
    assert result.n_frames == 12 and shard.extra["color_paired"] == 12


def _one_message_per_chunk(tmp: Path) -> tuple[Path, list[np.ndarray]]:
    raw = as_units(depth_metres(4), 0.001)
    bag = write_recording(
        tmp / "lz4.bag",
        raw,
        intrinsics=K,
        color=colours(4),
        color_offset_ns=1_000_000,
        compression="lz4",
        chunk_bytes=1,
    )
    return bag, [r * np.float32(0.001) for r in raw]


# the lz4 frame header, a record header inside the chunk, the last block
@pytest.mark.parametrize("at", [0, 30, -20], ids=["frame-header", "record-header", "last-block"])
def test_a_damaged_colour_chunk_loses_its_colour_and_keeps_every_depth_frame(tmp_path: Path, at: int) -> None:
    bag, metres = _one_message_per_chunk(tmp_path)
    damage_chunk(bag, "/camera/color/image_raw", 1, at)  # the colour of depth frame 1
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, bag)
    assert result.n_frames == 4 and result.skipped_frames == 0
    assert "damaged chunk left out: 0.068-0.068 s (1 message: /camera/color/image_raw)" in result.message
    shard = store.shard(result.shard_id)
    (span,) = shard.extra["skipped_spans"]
    assert span["start_ns"] == START + 2 * PERIOD + 1_000_000 and span["messages"] == {"/camera/color/image_raw": 1}
    assert shard.extra["color_paired"] == 3 and "skipped" not in shard.extra
    got = shard.read(["depth", "valid", "color"])
    for i, frame in enumerate(metres):
        want, valid = expected_depth(frame)
        np.testing.assert_array_equal(got["valid"][i], valid)
        np.testing.assert_allclose(got["depth"][i] / 1000.0, want, atol=0.0006)
    assert not got["color"][1].any() and got["color"][0].any() and got["color"][2].any()


def test_a_damaged_depth_chunk_is_a_skipped_frame_with_its_time(tmp_path: Path) -> None:
    bag, _ = _one_message_per_chunk(tmp_path)
    damage_chunk(bag, "/camera/depth/image_rect_raw", 2, 0)
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, bag, IngestOptions(recover=True, bad_frames="fail"))
    assert result.n_frames == 3 and result.skipped_frames == 1
    shard = store.shard(result.shard_id)
    assert shard.extra["skipped"] == [START + 3 * PERIOD] and shard.extra["skipped_frames"] == 1
    assert shard.extra["skipped_reasons"] == ["in a damaged chunk"]
    stamps = shard.read(["timestamp_ns"])["timestamp_ns"]
    assert list(stamps) == [START + k * PERIOD for k in (1, 2, 4)]


def test_a_damaged_chunk_with_bad_frames_fail_is_one_line_naming_its_span(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from cli.main import app
    from tests.conftest import tree_digest

    bag, _ = _one_message_per_chunk(tmp_path)
    damage_chunk(bag, "/camera/color/image_raw", 1, 0)
    store = tmp_path / "s.zarr"
    small_store(store)
    before = tree_digest(store)
    runner = CliRunner()
    failed = runner.invoke(app, ["ingest", "realsense", str(store), str(bag), "--bad-frames", "fail"])
    lines = [line for line in failed.output.splitlines() if line.startswith("error:")]
    assert failed.exit_code == 2 and len(lines) == 1 and "Traceback" not in failed.output, failed.output
    assert f"{bag}: damaged chunk at 0.068-0.068 s (1 message: /camera/color/image_raw; does not decompress" in lines[0]
    assert lines[0].endswith("--recover or --bad-frames skip leaves it out and keeps the rest")
    assert tree_digest(store) == before
    done = runner.invoke(app, ["ingest", "realsense", str(store), str(bag)])
    assert done.exit_code == 0 and "damaged chunk left out: 0.068-0.068 s" in done.output, done.output
