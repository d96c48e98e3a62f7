"""``--recover``: recordings cut short by a power loss, read as far as they go."""

from __future__ import annotations

import struct
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from depthkit.errors import DepthkitError
from depthkit.ingest.ros import IngestOptions, ingest_recording
from depthkit.samples.ros import write_recording
from depthkit.store import Store, open_store
from tests.conftest import REAL_BAG, needs_real_bag, tree_digest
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

N = 24


def _unindex(bag: Path, keep: float) -> None:
    """What `rosbag record` leaves on a power loss: index_pos still 0, the file cut at `keep` of its length."""
    data = bytearray(bag.read_bytes())
    at = data.index(b"index_pos=", 0, 4096) + len(b"index_pos=")
    data[at : at + 8] = bytes(8)
    bag.write_bytes(bytes(data[: int(len(data) * keep)]))


def _cut(path: Path, keep: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def _check_prefix(store: Store, shard_id: str, source_m: list[np.ndarray], least: int) -> int:
    """The shard holds source frames 0..n-1 exactly, with n between `least` and all of them."""
    shard = store.shard(shard_id)
    got = shard.read(["depth", "valid", "timestamp_ns"])
    n = shard.n_frames
    assert least <= n < len(source_m)
    np.testing.assert_array_equal(got["timestamp_ns"], START + (np.arange(n) + 1) * PERIOD)
    for i in range(n):
        want, valid = expected_depth(source_m[i])
        np.testing.assert_array_equal(got["valid"][i], valid)
        np.testing.assert_allclose(got["depth"][i] / 1000.0, want, atol=0.0006)
    assert shard.extra["recovered"] is True and shard.extra["frames_recovered"] == n
    return n


@pytest.mark.parametrize("compression", ["none", "bz2", "lz4"])
def test_ros1_bag_without_index(tmp_path: Path, compression: str) -> None:
    raw = as_units(depth_metres(N), 0.001)
    bag = write_recording(tmp_path / "cut.bag", raw, intrinsics=K, compression=compression, chunk_bytes=20_000)  # type: ignore[arg-type]
    _unindex(bag, 0.7)
    store = small_store(tmp_path / "s.zarr")
    before = tree_digest(store.local_path)
    with pytest.raises(DepthkitError, match=r"cut\.bag: .*not indexed.*--recover"):
        ingest_recording(store, bag)
    assert tree_digest(store.local_path) == before
    result = ingest_recording(store, bag, IngestOptions(recover=True))
    n = _check_prefix(store, result.shard_id, [r * np.float32(0.001) for r in raw], least=N // 2)
    assert f"recovered: {n} depth messages read" in result.message


@pytest.mark.parametrize("compression", ["none", "lz4"])  # bz2 streams whole 900 kB blocks: none to cut into
def test_ros1_bag_cut_inside_a_chunk_keeps_its_complete_messages(tmp_path: Path, compression: str) -> None:
    raw = as_units(depth_metres(N), 0.001)
    bag = write_recording(tmp_path / "one.bag", raw, intrinsics=K, compression=compression, chunk_bytes=1 << 30)  # type: ignore[arg-type]
    _unindex(bag, 0.5)  # one chunk for everything: only its streamed-out head is left
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, bag, IngestOptions(recover=True))
    _check_prefix(store, result.shard_id, [r * np.float32(0.001) for r in raw], least=N // 4)


@pytest.mark.parametrize("storage", ["mcap-ros1", "mcap"])
def test_mcap_without_summary(tmp_path: Path, storage: str) -> None:
    if storage == "mcap":  # rosbags' ROS2 writer chunks at 1 MiB: frames large enough for several chunks
        rng = np.random.default_rng(3)
        metres = [np.round(rng.uniform(0.5, 8.0, (240, 320)), 3).astype(np.float32) for _ in range(N)]
        kw: dict[str, Any] = {"storage": "mcap", "intrinsics": (200.0, 200.0, 159.5, 119.5)}
    else:
        metres = [r * np.float32(0.001) for r in as_units(depth_metres(N), 0.001)]
        kw = {"storage": "mcap-ros1", "intrinsics": K, "chunk_bytes": 20_000}
    name = "cut.mcap" if storage == "mcap-ros1" else "cut"
    rec = write_recording(tmp_path / name, [np.round(m * 1000).astype(np.uint16) for m in metres], **kw)
    target = rec if rec.is_file() else next(rec.glob("*.mcap"))
    if rec.is_dir():
        (rec / "metadata.yaml").unlink()  # ros2 bag record writes it on close
    _cut(target, 0.8)
    store = create_small(tmp_path, (27, 48) if storage == "mcap-ros1" else (120, 160))
    with pytest.raises(DepthkitError, match="--recover"):
        ingest_recording(store, rec)
    result = ingest_recording(store, rec, IngestOptions(recover=True))
    shard = store.shard(result.shard_id)
    assert 0 < shard.n_frames < N and shard.extra["recovered"] is True
    np.testing.assert_array_equal(
        shard.read(["timestamp_ns"])["timestamp_ns"], START + (np.arange(shard.n_frames) + 1) * PERIOD
    )
    if storage == "mcap-ros1":
        _check_prefix(store, result.shard_id, metres, least=N // 2)


def create_small(tmp: Path, hw: tuple[int, int]) -> Store:
    from depthkit.store import create_store

    return create_store(tmp / "s.zarr", height=hw[0], width=hw[1], max_depth_m=10.0)


def _unclosed_ros2(tmp: Path, storage: str, n: int) -> tuple[Path, list[np.ndarray]]:
    """A ROS2 bag as a recorder that lost power leaves it: storage files, no metadata.yaml."""
    raw = as_units(depth_metres(n), 0.001)
    rec = write_recording(tmp / "bag", raw, storage=storage, intrinsics=K)  # type: ignore[arg-type]
    (rec / "metadata.yaml").unlink()
    return rec, [r * np.float32(0.001) for r in raw]


@pytest.mark.parametrize(("storage", "where"), [("sqlite3", "folder"), ("sqlite3", "file"), ("mcap", "folder")])
def test_ros2_bag_without_metadata_needs_recover(tmp_path: Path, storage: str, where: str) -> None:
    rec, metres = _unclosed_ros2(tmp_path, storage, 5)
    suffix = ".db3" if storage == "sqlite3" else ".mcap"
    target = rec if where == "folder" else next(rec.glob("*.db3"))
    store = small_store(tmp_path / "s.zarr")
    before = tree_digest(store.local_path)
    with pytest.raises(DepthkitError) as refused:
        ingest_recording(store, target)
    line = str(refused.value)
    assert "\n" not in line and line.startswith(f"{target}: ") and "metadata.yaml" in line
    assert f"--recover reads its {suffix} storage file(s)" in line
    assert tree_digest(store.local_path) == before
    result = ingest_recording(store, target, IngestOptions(recover=True))
    shard = store.shard(result.shard_id)
    assert result.n_frames == shard.n_frames == 5
    assert shard.extra["recovered"] is True and shard.extra["frames_recovered"] == 5
    assert "recovered: 5 depth messages read" in result.message
    got = shard.read(["depth", "valid", "timestamp_ns"])
    np.testing.assert_array_equal(got["timestamp_ns"], START + (np.arange(5) + 1) * PERIOD)
    for i, m in enumerate(metres):
        want, valid = expected_depth(m)
        np.testing.assert_array_equal(got["valid"][i], valid)
        np.testing.assert_allclose(got["depth"][i] / 1000.0, want, atol=0.0006)


def test_ros2_bag_with_metadata_is_not_marked_recovered(tmp_path: Path) -> None:
    rec = write_recording(tmp_path / "bag", as_units(depth_metres(3), 0.001), storage="sqlite3", intrinsics=K)
    store = small_store(tmp_path / "s.zarr")
    for recover in (False, True):
        result = ingest_recording(store, rec, IngestOptions(recover=recover, replace=True))
        extra = store.shard(result.shard_id).extra
        assert result.n_frames == 3 and "recovered" not in extra and "frames_recovered" not in extra


def test_cli_refuses_a_ros2_folder_without_metadata_then_recovers(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from cli.main import app

    rec, _ = _unclosed_ros2(tmp_path, "sqlite3", 4)
    store = tmp_path / "s.zarr"
    small_store(store)
    before = tree_digest(store)
    runner = CliRunner()
    failed = runner.invoke(app, ["ingest", "realsense", str(store), str(rec)])
    assert failed.exit_code == 2 and "Traceback" not in failed.output
    assert "metadata.yaml" in failed.output and "--recover" in failed.output
    assert tree_digest(store) == before
    done = runner.invoke(app, ["ingest", "realsense", str(store), str(rec), "--recover"])
    assert done.exit_code == 0, done.output
    assert "recovered: 4 depth messages read" in done.output
    opened = open_store(store)
    (shard_id,) = opened.shard_ids()
    assert opened.shard(shard_id).extra["recovered"] is True and opened.shard(shard_id).extra["frames_recovered"] == 4


def test_recover_on_an_intact_bag_changes_nothing(tmp_path: Path) -> None:
    raw = as_units(depth_metres(3), 0.001)
    bag = write_recording(tmp_path / "whole.bag", raw, intrinsics=K)
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, bag, IngestOptions(recover=True))
    assert result.n_frames == 3 and "recovered" not in store.shard(result.shard_id).extra


def test_garbage_is_not_recovered(tmp_path: Path) -> None:
    bad = tmp_path / "noise.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 8)
    store = small_store(tmp_path / "s.zarr")
    with pytest.raises(DepthkitError, match=r"noise\.bag: no complete connection record .*nothing to recover"):
        ingest_recording(store, bad, IngestOptions(recover=True))
    assert not list(store.shard_ids())


@needs_real_bag
def test_real_recorder_bag_without_its_index(tmp_path: Path) -> None:
    bag = tmp_path / "real_cut.bag"
    bag.write_bytes(REAL_BAG.read_bytes())
    data = bag.read_bytes()
    index_at = data.rindex(b"op=\x07")  # the index section starts with the connection records
    bag.write_bytes(data[:index_at])
    _unindex(bag, 1.0)
    store = small_store(tmp_path / "s.zarr")
    whole = ingest_recording(small_store(tmp_path / "whole.zarr"), REAL_BAG)
    result = ingest_recording(store, bag, IngestOptions(recover=True))
    assert result.n_frames == whole.n_frames == 2


def test_cli_names_the_flag_then_recovers(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from cli.main import app

    raw = as_units(depth_metres(N), 0.001)
    bag = write_recording(tmp_path / "cut.bag", raw, intrinsics=K, chunk_bytes=20_000)
    _unindex(bag, 0.7)
    store = tmp_path / "s.zarr"
    small_store(store)
    before = tree_digest(store)
    runner = CliRunner()
    failed = runner.invoke(app, ["ingest", "realsense", str(store), str(bag)])
    assert failed.exit_code == 2 and "--recover" in failed.output and "Traceback" not in failed.output
    assert tree_digest(store) == before
    done = runner.invoke(app, ["ingest", "realsense", str(store), str(bag), "--recover"])
    assert done.exit_code == 0, done.output
    assert "recovered:" in done.output


# --- MCAP: the chunk the cut falls in ----------------------------------------------------

_DEPTH_TOPIC = "/camera/depth/image_rect_raw"


def _one_chunk_mcap(tmp: Path, compression: str, n: int) -> tuple[Path, list[np.ndarray]]:
    """A ROS1-profile .mcap whose frames all sit in one chunk, compressed with `compression`."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    raw = as_units(depth_metres(n), 0.001)
    zstd = write_recording(tmp / "zstd.mcap", raw, storage="mcap-ros1", intrinsics=K, chunk_bytes=1 << 30)
    if compression == "zstd":
        return zstd, [r * np.float32(0.001) for r in raw]
    out = tmp / f"{compression}.mcap"
    with open(zstd, "rb") as src, open(out, "wb") as dst:
        writer = Writer(dst, chunk_size=1 << 30, compression=CompressionType[compression.upper()])
        writer.start(profile="ros1", library="depthkit")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in make_reader(src).iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas.get(channel.schema_id, 0)
                )
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time)
        writer.finish()
    return out, [r * np.float32(0.001) for r in raw]


def _chunk_at(data: bytes) -> tuple[int, int, int]:
    """(record start, records start, records length) of the first chunk record."""
    pos = 8
    while True:
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == 0x06:
            (clen,) = struct.unpack_from("<I", data, pos + 9 + 28)
            at = pos + 9 + 32 + clen
            (rlen,) = struct.unpack_from("<Q", data, at)
            return pos, at + 8, rlen
        pos += 9 + length


def _decodable(compression: str, data: bytes) -> bytes:
    """What the compression library itself gets out of the head of a chunk's records."""
    if compression == "none":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompressobj().decompress(data)
    from lz4.frame import LZ4FrameDecompressor

    return bytes(LZ4FrameDecompressor().decompress(data))


def _complete_depth_messages(records: bytes, depth_channel: int) -> int:
    """Depth message records wholly inside `records` (a chunk's uncompressed head)."""
    pos, n = 0, 0
    while pos + 9 <= len(records):
        op, length = struct.unpack_from("<BQ", records, pos)
        if pos + 9 + length > len(records):
            break
        if op == 0x05 and struct.unpack_from("<H", records, pos + 9)[0] == depth_channel:
            n += 1
        pos += 9 + length
    return n


def _depth_channel(path: Path) -> int:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return next(c.id for c in summary.channels.values() if c.topic == _DEPTH_TOPIC)


@pytest.mark.parametrize("compression", ["none", "zstd", "lz4"])
def test_mcap_cut_inside_a_chunk_keeps_its_complete_messages(tmp_path: Path, compression: str) -> None:
    n_all = 96  # several zstd (128 kB) and lz4 (64 kB) blocks in the one chunk
    rec, metres = _one_chunk_mcap(tmp_path, compression, n_all)
    depth_channel = _depth_channel(rec)
    data = rec.read_bytes()
    _, records_at, rlen = _chunk_at(data)
    cut = records_at + int(rlen * 0.6)  # after about 60 % of the chunk's messages
    rec.write_bytes(data[:cut])
    want = _complete_depth_messages(_decodable(compression, data[records_at:cut]), depth_channel)
    assert 0 < want < n_all, want
    store = small_store(tmp_path / "s.zarr")
    with pytest.raises(DepthkitError, match="--recover"):
        ingest_recording(store, rec)
    result = ingest_recording(store, rec, IngestOptions(recover=True))
    assert _check_prefix(store, result.shard_id, metres, least=1) == want
    assert f"recovered: {want} depth messages read" in result.message


@pytest.mark.parametrize(
    ("compression", "where", "says"),
    [
        ("zstd", "header", "no complete channel record before the cut; nothing to recover"),
        ("none", "header", "no complete channel record before the cut; nothing to recover"),
        ("zstd", "first block", "no complete channel record before the cut; nothing to recover"),
        ("none", "first message", "recording is empty (no messages)"),
    ],
)
def test_cli_mcap_cut_before_any_complete_message(tmp_path: Path, compression: str, where: str, says: str) -> None:
    from typer.testing import CliRunner

    from cli.main import app

    rec, _ = _one_chunk_mcap(tmp_path, compression, 24)
    data = rec.read_bytes()
    chunk_at, records_at, _ = _chunk_at(data)
    if where == "header":
        cut = chunk_at + 9 + 20  # inside the chunk's fixed fields
    elif where == "first block":
        cut = records_at + 1000  # no zstd block is complete yet
    else:
        pos = records_at
        while data[pos] != 0x05:
            pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
        cut = pos + 9 + struct.unpack_from("<Q", data, pos + 1)[0] - 1  # one byte short of the first message
    rec.write_bytes(data[:cut])
    store = tmp_path / "s.zarr"
    small_store(store)
    before = tree_digest(store)
    failed = CliRunner().invoke(app, ["ingest", "realsense", str(store), str(rec), "--recover"])
    assert failed.exit_code == 2 and "Traceback" not in failed.output
    lines = [line for line in failed.output.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and says in lines[0] and str(rec) in lines[0], failed.output
    assert tree_digest(store) == before


@pytest.mark.parametrize("field", ["uncompressed size", "records length", "all"])
def test_mcap_hostile_chunk_sizes_allocate_nothing(tmp_path: Path, field: str) -> None:
    rec, _ = _one_chunk_mcap(tmp_path, "zstd", 24)
    data = bytearray(rec.read_bytes())
    chunk_at, records_at, rlen = _chunk_at(bytes(data))
    del data[records_at + rlen :]  # the power went after the chunk: no summary to read instead
    huge = struct.pack("<Q", 2**60)
    if field in ("uncompressed size", "all"):
        data[chunk_at + 9 + 16 : chunk_at + 9 + 24] = huge
    if field in ("records length", "all"):
        data[records_at - 8 : records_at] = huge
    if field == "all":
        data[chunk_at + 1 : chunk_at + 9] = huge
    rec.write_bytes(bytes(data))
    store = small_store(tmp_path / "s.zarr")
    tracemalloc.start()
    began = time.monotonic()
    try:
        with pytest.raises(DepthkitError, match="nothing to recover"):
            ingest_recording(store, rec, IngestOptions(recover=True))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert time.monotonic() - began < 20 and peak < 64 << 20
    assert not list(store.shard_ids())


def test_ros1_bag_without_index_with_a_damaged_chunk_keeps_the_rest(tmp_path: Path) -> None:
    """A chunk that does not decompress, in a bag cut short: left out, its span said, the rest recovered."""
    raw = as_units(depth_metres(4), 0.001)
    bag = write_recording(
        tmp_path / "cut.bag",
        raw,
        intrinsics=K,
        color=colours(4),
        color_offset_ns=1_000_000,
        compression="lz4",
        chunk_bytes=1,
    )
    damage_chunk(bag, "/camera/color/image_raw", 1, 0)
    _unindex(bag, 1.0)
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, bag, IngestOptions(recover=True, bad_frames="fail"))
    assert result.n_frames == 4 and "damaged chunk left out: 0.068-0.068 s (1 message: /camera/color/image_raw)" in (
        result.message
    )
    shard = store.shard(result.shard_id)
    (span,) = shard.extra["skipped_spans"]
    assert span["start_ns"] == span["end_ns"] == START + 2 * PERIOD + 1_000_000
    assert shard.extra["color_paired"] == 3 and shard.extra["recovered"] is True
    got = shard.read(["depth", "valid"])
    for i, frame in enumerate(raw):
        want, valid = expected_depth(frame * np.float32(0.001))
        np.testing.assert_array_equal(got["valid"][i], valid)
        np.testing.assert_allclose(got["depth"][i] / 1000.0, want, atol=0.0006)
