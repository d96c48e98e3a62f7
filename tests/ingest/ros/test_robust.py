"""Recordings as they come off robots: sparse frames, bad frames, empty topics, bad recordings in a batch."""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2
from typer.testing import CliRunner

from cli.main import app
from depthkit.ingest.errors import IngestError
from depthkit.ingest.ros import IngestOptions, ingest_many, ingest_recording
from depthkit.ingest.ros import decode as dec
from depthkit.samples import ros_messages as enc
from depthkit.samples.ros import write_recording
from depthkit.store import open_store
from tests.conftest import REAL_BAG, needs_real_bag, tree_digest
from tests.ingest.ros.helpers import PERIOD, START, K, as_units, depth_metres, expected_depth, small_store

runner = CliRunner()
IMAGE, COMPRESSED, INFO = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo"
DEPTH = "/camera/depth/image_rect_raw"


def _stored_m(store_path: Path, shard_id: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    store = open_store(store_path)
    got = store.shard(shard_id).read(["depth", "valid", "timestamp_ns"])
    return got["depth"].astype(np.float32) * np.float32(0.001), got["valid"], got["timestamp_ns"]


def _write_bag(path: Path, payloads: list[tuple[str, bytes | Callable[[int], bytes]]]) -> Path:
    """A driver-style ROS1 bag: camera_info, then one message per (msgtype, data) at 30 fps."""
    ts = enc.typestore_for(1)
    with Writer1(path) as w:
        info = w.add_connection("/camera/depth/camera_info", INFO, typestore=ts)
        msg = enc.camera_info_msg(ts, 1, START, 64, 48, K)
        w.write(info, START, bytes(ts.serialize_ros1(msg, INFO)))
        conns = {}
        for i, (msgtype, data) in enumerate(payloads):
            topic = DEPTH if msgtype == IMAGE else f"{DEPTH}/compressedDepth"
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            t = START + (i + 1) * PERIOD
            w.write(conns[topic], t, data(t) if callable(data) else data)
    return path


def _compressed(
    frame: np.ndarray, method: str, *, body: Callable[[bytes], bytes] = lambda b: b
) -> Callable[[int], bytes]:
    fmt, data = enc.encode_compressed_depth(frame, method)  # type: ignore[arg-type]
    ts = enc.typestore_for(1)

    def make(t: int) -> bytes:
        return bytes(ts.serialize_ros1(enc.compressed_msg(ts, 1, t, fmt, body(data)), COMPRESSED))

    return make


def _raw(frame: np.ndarray, encoding: str = "16UC1") -> Callable[[int], bytes]:
    ts = enc.typestore_for(1)
    return lambda t: bytes(ts.serialize_ros1(enc.image_msg(ts, 1, t, frame, encoding), IMAGE))


# -- 1. sparse and blank RVL frames -------------------------------------------------------


@pytest.mark.parametrize("transport", ["rvl", "png"])
def test_sparse_and_blank_frames_ingest_exactly(tmp_path: Path, transport: str) -> None:
    metres = depth_metres(4)
    metres[1][:] = 0.0  # covered lens: all zero, 4 RVL bytes
    metres[2][:] = 0.0
    metres[2][30, 10:13] = 2.5  # three valid pixels
    metres[3][metres[3] < 7.5] = 0.0  # mostly sky
    raw = as_units(metres, 0.001)
    _, blank = enc.encode_compressed_depth(raw[1], transport)  # type: ignore[arg-type]
    if transport == "rvl":
        assert len(blank) == 12 + 8 + 4  # header, size, one word: 48 x 64 zeros, no values
    rec = write_recording(tmp_path / f"sparse_{transport}.bag", raw, transport=transport, intrinsics=K)  # type: ignore[arg-type]
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, rec)
    assert result.n_frames == 4 and result.skipped_frames == 0
    depth, valid, _ = _stored_m(tmp_path / "s.zarr", result.shard_id)
    for i, frame in enumerate(raw):
        want, want_valid = expected_depth(frame * np.float32(0.001))
        np.testing.assert_array_equal(valid[i], want_valid)
        np.testing.assert_allclose(depth[i], want, atol=0.0006)
    assert not valid[1].any() and 0 < valid[2].sum() <= 3


def test_rvl_is_corrupt_only_when_its_stream_ends_early() -> None:
    frame = np.zeros((480, 640), np.uint16)
    frame[200, 300:310] = 1500
    body = struct.pack("<II", 640, 480) + enc.encode_rvl(frame)
    header = struct.pack("<iff", 0, 0.0, 0.0)
    msg = dec.CompressedMsg(0, "16UC1; compressedDepth rvl", memoryview(header + body))
    np.testing.assert_array_equal(dec.decode_compressed_depth(msg)[0], frame)
    assert len(body) < 100  # 307,200 pixels from a few dozen bytes: no ratio rule
    short = dec.CompressedMsg(0, msg.format, memoryview(header + struct.pack("<II", 640, 481) + body[8:]))
    with pytest.raises(dec.DecodeError, match="ends before the image is complete"):
        dec.decode_compressed_depth(short)
    huge = dec.CompressedMsg(0, msg.format, memoryview(header + struct.pack("<II", 1 << 20, 1 << 20) + body[8:]))
    with pytest.raises(dec.DecodeError, match="declares"):  # refused before anything is allocated
        dec.decode_compressed_depth(huge)


# -- issue 18: crafted PNG headers ----------------------------------------------------------


def _png(width: int, height: int, idat: bytes, *, bit_depth: int = 16, colour: int = 0) -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


@pytest.mark.parametrize(
    ("png", "message"),
    [
        (_png(60000, 60000, zlib.compress(b"\x00" * 100)), "declares 60000x60000"),
        (_png(8000, 8000, zlib.compress(b"\x00" * 100)), "more than its"),
        (_png(64, 48, zlib.compress(b"\x00" * 100), bit_depth=8), "bit depth 8"),
        (_png(64, 48, zlib.compress(b"\x00" * 100), colour=2), "colour type 2"),
        (_png(64, 48, zlib.compress(b"\x00" * 100))[:-20], "runs past the end"),
        (b"\x89PNG\r\n\x1a\n" + b"\x00" * 30, "13-byte IHDR"),
        (b"GIF89a" + b"\x00" * 40, "not a PNG"),
    ],
    ids=["huge", "ratio", "8-bit", "rgb", "truncated", "no-ihdr", "not-png"],
)
def test_crafted_png_is_refused_before_decoding(png: bytes, message: str) -> None:
    assert len(png) < 200  # what a crafted message costs its sender
    msg = dec.CompressedMsg(0, "16UC1; compressedDepth png", memoryview(struct.pack("<iff", 0, 0.0, 0.0) + png))
    with pytest.raises(dec.DecodeError, match=message):
        dec.decode_compressed_depth(msg)


def test_crafted_png_in_a_recording(tmp_path: Path) -> None:
    good = as_units(depth_metres(3), 0.001)
    bomb = _png(30000, 10000, zlib.compress(b"\x00" * 100))
    payloads: list[tuple[str, bytes | Callable[[int], bytes]]] = [(COMPRESSED, _compressed(f, "png")) for f in good]
    payloads.insert(1, (COMPRESSED, _compressed(good[0], "png", body=lambda b: b[:12] + bomb)))
    bag = _write_bag(tmp_path / "bomb.bag", payloads)
    store = tmp_path / "s.zarr"
    small_store(store)
    r = runner.invoke(app, ["ingest", "realsense", str(store), str(bag), "--bad-frames", "fail"])
    assert r.exit_code == 2 and "Traceback" not in r.output
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1 and str(bag) in lines[0] and "frame 1" in lines[0] and "30000x10000" in lines[0]
    r = runner.invoke(app, ["ingest", "realsense", str(store), str(bag)])
    assert r.exit_code == 0 and "1 bad frame(s) skipped" in r.output, r.output
    assert open_store(store).shard(open_store(store).shard_ids()[0]).n_frames == 3


# -- 2. a bad frame inside a good recording --------------------------------------------------


def test_bad_frames_are_skipped_counted_and_kept_in_attrs(tmp_path: Path) -> None:
    frames = as_units(depth_metres(6), 0.001)
    payloads: list[tuple[str, bytes | Callable[[int], bytes]]] = [(COMPRESSED, _compressed(f, "png")) for f in frames]
    payloads[1] = (COMPRESSED, _compressed(frames[1], "png", body=lambda b: b[: len(b) // 2]))  # truncated
    payloads[3] = (COMPRESSED, _compressed(frames[3][:24, :32].copy(), "png"))  # wrong size
    payloads[4] = (COMPRESSED, lambda t: _compressed(frames[4], "png")(t).replace(b"16UC1;", b"8UC3; "))
    bag = _write_bag(tmp_path / "bad_frames.bag", payloads)
    store = small_store(tmp_path / "s.zarr")
    before = tree_digest(tmp_path / "s.zarr")
    with pytest.raises(IngestError, match=r"frame 1: PNG chunk .IDAT. of \d+ bytes runs past the end"):
        ingest_recording(store, bag, IngestOptions(bad_frames="fail"))
    assert tree_digest(tmp_path / "s.zarr") == before
    result = ingest_recording(store, bag)
    assert result.n_frames == 3 and result.skipped_frames == 3 and "3 bad frame(s) skipped" in result.message
    extra = store.shard(result.shard_id).extra
    stamps = [START + (i + 1) * PERIOD for i in (1, 3, 4)]
    assert extra["skipped"] == stamps and extra["skipped_frames"] == 3
    assert any("size changes mid-recording" in why for why in extra["skipped_reasons"])
    assert any("unsupported compressedDepth source encoding '8UC3'" in why for why in extra["skipped_reasons"])
    depth, valid, stamps_stored = _stored_m(tmp_path / "s.zarr", result.shard_id)
    np.testing.assert_array_equal(stamps_stored, [START + (i + 1) * PERIOD for i in (0, 2, 5)])
    for k, i in enumerate((0, 2, 5)):
        want, want_valid = expected_depth(frames[i] * np.float32(0.001))
        np.testing.assert_array_equal(valid[k], want_valid)
        np.testing.assert_allclose(depth[k], want, atol=0.0006)


def test_all_frames_bad_names_the_first_reason(tmp_path: Path) -> None:
    frames = as_units(depth_metres(2), 0.001)
    bag = _write_bag(tmp_path / "all_bad.bag", [(IMAGE, _raw(f, "yuv422")) for f in frames])
    with pytest.raises(IngestError, match=r"all 2 frame\(s\) bad \(frame 0: unsupported depth encoding 'yuv422'"):
        ingest_recording(small_store(tmp_path / "s.zarr"), bag)


# -- 3. topics with no messages -----------------------------------------------------------------


def _ros2_record_all(path: Path, frames: list[np.ndarray], *, aligned: bool = False) -> Path:
    """What `ros2 bag record -a` of the realsense-ros driver lists: empty compressedDepth transports."""
    ts = enc.typestore_for(2)
    prefix = "/camera/camera"
    with Writer2(path, version=9) as w:
        for empty in (
            "color/image_raw/compressedDepth",
            "infra1/image_rect_raw/compressedDepth",
            "infra2/image_rect_raw/compressedDepth",
            "depth/image_rect_raw/compressedDepth",
        ):
            w.add_connection(f"{prefix}/{empty}", COMPRESSED, typestore=ts)
        info = w.add_connection(f"{prefix}/depth/camera_info", INFO, typestore=ts)
        w.write(info, START, bytes(ts.serialize_cdr(enc.camera_info_msg(ts, 2, START, 64, 48, K), INFO)))
        names = ["depth/image_rect_raw"] + (["aligned_depth_to_color/image_raw"] if aligned else [])
        conns = [w.add_connection(f"{prefix}/{n}", IMAGE, typestore=ts) for n in names]
        for i, f in enumerate(frames):
            t = START + (i + 1) * PERIOD
            for c in conns[: 1 + (i < 2)]:
                w.write(c, t, bytes(ts.serialize_cdr(enc.image_msg(ts, 2, t, f, "16UC1"), IMAGE)))
    return path


def test_empty_topics_are_ignored(tmp_path: Path) -> None:
    frames = as_units(depth_metres(3), 0.001)
    bag = _ros2_record_all(tmp_path / "all", frames)
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, bag)
    assert result.n_frames == 3
    assert store.shard(result.shard_id).extra["depth_topic"] == "/camera/camera/depth/image_rect_raw"


def test_several_real_depth_streams_are_listed_with_counts(tmp_path: Path) -> None:
    bag = _ros2_record_all(tmp_path / "two", as_units(depth_metres(3), 0.001), aligned=True)
    with pytest.raises(IngestError) as info:
        ingest_recording(small_store(tmp_path / "s.zarr"), bag)
    text = str(info.value)
    assert "/camera/camera/aligned_depth_to_color/image_raw (2 messages)" in text
    assert "/camera/camera/depth/image_rect_raw (3 messages)" in text
    assert "compressedDepth" not in text and "--depth-topic" in text


# -- 4. a bad recording in a batch -----------------------------------------------------------------


def _batch(tmp_path: Path) -> list[Path]:
    a = write_recording(tmp_path / "a.bag", as_units(depth_metres(2, seed=1), 0.001), intrinsics=K)
    b = write_recording(tmp_path / "b.bag", as_units(depth_metres(2, seed=2), 0.001), intrinsics=K)
    b.write_bytes(b.read_bytes()[:3000])  # cut short
    c = write_recording(tmp_path / "c.bag", as_units(depth_metres(3, seed=3), 0.001), intrinsics=K)
    return [a, b, c]


def test_batch_goes_on_past_a_bad_recording(tmp_path: Path) -> None:
    a, b, c = _batch(tmp_path)
    store = tmp_path / "s.zarr"
    r = runner.invoke(app, ["ingest", "realsense", str(store), str(a), str(b), str(c)])
    assert r.exit_code == 2 and "Traceback" not in r.output
    rows = {line.split()[0]: line for line in r.output.splitlines() if line.startswith(str(tmp_path))}
    assert rows[str(a)].split()[1] == "2" and rows[str(c)].split()[1] == "3"
    assert "FAILED: unreadable or corrupt recording" in rows[str(b)]
    assert "1 of 3 recording(s) failed (b.bag)" in r.output
    s = open_store(store)
    assert sorted(s.shard(i).sequence for i in s.shard_ids()) == ["a", "c"]
    assert not any((store / ".staging").glob("*")) if (store / ".staging").exists() else True
    # again: a and c are already in; b still fails, nothing changes
    before = tree_digest(store)
    r = runner.invoke(app, ["ingest", "realsense", str(store), str(a), str(b), str(c)])
    assert r.exit_code == 2 and "2 skipped" in r.output and tree_digest(store) == before


def test_fail_fast_stops_at_the_first(tmp_path: Path) -> None:
    a, b, c = _batch(tmp_path)
    store = small_store(tmp_path / "s.zarr")
    lines: list[str] = []
    results = ingest_many(store, [a, b, c], IngestOptions(fail_fast=True), say=lines.append)
    assert [r.failed for r in results] == [False, True, True]
    assert "not attempted" in (results[2].error or "")
    assert [store.shard(i).sequence for i in store.shard_ids()] == ["a"]
    assert "FAILED" in lines[-1]


def test_single_bad_recording_raises_as_before(tmp_path: Path) -> None:
    _, b, _ = _batch(tmp_path)
    with pytest.raises(IngestError, match="unreadable or corrupt"):
        ingest_many(small_store(tmp_path / "s.zarr"), [b], say=lambda _: None)


def test_a_fresh_store_of_a_batch_that_all_failed_is_removed(tmp_path: Path) -> None:
    _, b, _ = _batch(tmp_path)
    other = tmp_path / "b2.bag"
    other.write_bytes(b"not a bag")
    r = runner.invoke(app, ["ingest", "realsense", str(tmp_path / "new.zarr"), str(b), str(other)])
    assert r.exit_code == 2 and not (tmp_path / "new.zarr").exists()


# -- issue 18: two processes ingesting the same recording ---------------------------------------


def test_a_lost_commit_race_counts_as_already_in_the_store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rec = write_recording(tmp_path / "r.bag", as_units(depth_metres(3), 0.001), intrinsics=K)
    path = tmp_path / "s.zarr"
    store = small_store(path)
    other = open_store(path, "a")  # a second process's handle on the same store
    check = store.find_source

    def check_then_lose(sha256: str, **extra: object) -> list[str]:
        found = check(sha256, **extra)  # nothing there yet ...
        ingest_recording(other, rec)  # ... and the other process commits the same recording meanwhile
        return found

    monkeypatch.setattr(store, "find_source", check_then_lose)
    result = ingest_recording(store, rec)
    assert result.skipped and not result.failed and "another process" in result.message
    assert open_store(path).shard_ids() == [result.shard_id]
    assert not list((path / ".staging").glob("*"))


def test_two_processes_ingesting_the_same_batch(tmp_path: Path) -> None:
    import subprocess
    import sys

    bags = [
        write_recording(tmp_path / f"{name}.bag", as_units(depth_metres(2, seed=i), 0.001), intrinsics=K)
        for i, name in enumerate("abcd")
    ]
    store = tmp_path / "s.zarr"
    small_store(store)
    cmd = [sys.executable, "-m", "cli.main", "ingest", "realsense", str(store), *map(str, bags)]
    root = Path(__file__).resolve().parents[3]
    procs = [subprocess.Popen(cmd, cwd=root, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for _ in "12"]
    outputs = [p.communicate(timeout=300)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    s = open_store(store)
    assert sorted(s.shard(i).sequence for i in s.shard_ids()) == ["a", "b", "c", "d"]
    committed = sum(int(out.strip().splitlines()[-1].split()[3]) for out in outputs)
    assert committed == 4, outputs  # "N frames from K recording(s); M skipped": every recording once


def test_crafted_jpeg_colour_is_refused_before_decoding() -> None:
    _, jpeg = enc.encode_compressed_color(np.zeros((48, 64, 3), np.uint8))
    sof = jpeg.index(b"\xff\xc0")
    huge = jpeg[: sof + 5] + struct.pack(">HH", 60000, 60000) + jpeg[sof + 9 :]
    assert dec.decode_compressed_color(dec.CompressedMsg(0, "rgb8; jpeg", memoryview(jpeg))).shape == (48, 64, 3)
    with pytest.raises(dec.DecodeError, match="declares 60000x60000"):
        dec.decode_compressed_color(dec.CompressedMsg(0, "rgb8; jpeg", memoryview(huge)))
    with pytest.raises(dec.DecodeError, match="runs past the end"):
        dec.decode_compressed_color(dec.CompressedMsg(0, "rgb8; jpeg", memoryview(jpeg[: sof + 6])))


def test_a_bad_colour_frame_is_stored_black_and_counted(tmp_path: Path) -> None:
    frames = as_units(depth_metres(3), 0.001)
    ts = enc.typestore_for(1)
    bag = _write_bag(tmp_path / "colour.bag", [(IMAGE, _raw(f)) for f in frames])
    rgb = np.full((48, 64, 3), 200, np.uint8)
    fmt, jpeg = enc.encode_compressed_color(rgb)
    out = tmp_path / "colour2.bag"  # the depth bag's messages, plus a colour stream
    with Writer1(out) as w:
        with AnyReader([bag]) as reader:
            conns = {c.topic: w.add_connection(c.topic, c.msgtype, typestore=ts) for c in reader.connections}
            for conn, t, raw in reader.messages():
                w.write(conns[conn.topic], t, raw)
        colour = w.add_connection("/camera/color/image_raw/compressed", COMPRESSED, typestore=ts)
        for i in range(3):
            t = START + (i + 1) * PERIOD
            data = jpeg if i != 1 else jpeg[:40]  # frame 1: cut inside its header
            w.write(colour, t, bytes(ts.serialize_ros1(enc.compressed_msg(ts, 1, t, fmt, data), COMPRESSED)))
    store = small_store(tmp_path / "s.zarr")
    with pytest.raises(IngestError, match="color/image_raw/compressed frame 1"):
        ingest_recording(store, out, IngestOptions(bad_frames="fail"))
    result = ingest_recording(store, out)
    shard = store.shard(result.shard_id)
    assert result.n_frames == 3 and shard.extra["color_skipped"] == 1
    got = shard.read(["color"])["color"]
    assert not got[1].any() and got[0].mean() > 150 and got[2].mean() > 150


@needs_real_bag
def test_a_bad_frame_in_the_real_recording(tmp_path: Path) -> None:
    """The real D435 sample rewritten message for message, its first depth frame cut to half its pixels."""
    out = tmp_path / "real_one_bad.bag"
    depth_topic = "/device_0/sensor_0/Depth_0/image/data"
    with AnyReader([REAL_BAG]) as reader, Writer1(out) as w:
        conns = {
            c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
            for c in reader.connections
        }
        cut = False
        for conn, t, raw in reader.messages():
            if conn.topic == depth_topic and not cut:
                raw, cut = raw[: len(raw) // 2], True  # the data field now claims more than the message holds
            w.write(conns[conn.id], t, raw)
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, out)
    extra = store.shard(result.shard_id).extra
    assert result.n_frames == 1 and result.skipped_frames == 1 and extra["skipped"] == [360_815_089_000]
    assert list(store.shard(result.shard_id).read(["timestamp_ns"])["timestamp_ns"]) == [360_981_765_000]
