"""`Recording.heads`: the planning pass's message heads, read in place where the container allows."""

from __future__ import annotations

from pathlib import Path

import pytest

from depthkit.ingest.ros import IngestOptions, ingest_recording
from depthkit.ingest.ros.reader import _RosbagsRecording, open_recording
from depthkit.ingest.ros.stream import HEAD_BYTES
from depthkit.samples.ros import write_recording
from tests.conftest import FIXTURES
from tests.ingest.ros.helpers import K, as_units, colours, depth_metres, small_store

REAL_BAG = FIXTURES / "realsense" / "single_depth_color_640x480.bag"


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


def test_heads_of_the_real_recording_match_its_messages() -> None:
    if not REAL_BAG.exists():
        pytest.skip(f"{REAL_BAG} is absent (a clone without ../shared/)")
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
