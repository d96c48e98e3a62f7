from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from typer.testing import CliRunner

from cli.main import app
from depthkit.geometry import Intrinsics
from depthkit.ingest.errors import IngestError
from depthkit.ingest.ros import IngestOptions, ingest_recording
from depthkit.samples.ros import write_recording
from depthkit.samples.ros_messages import image_msg, typestore_for
from depthkit.store import open_store
from tests.conftest import tree_digest
from tests.ingest.ros.helpers import K, as_units, colours, depth_metres, small_store

runner = CliRunner()


def _frames(n: int = 5) -> list[np.ndarray]:
    return as_units(depth_metres(n), 0.001)


def truncated(tmp: Path) -> Path:
    p = write_recording(tmp / "truncated.bag", _frames(), intrinsics=K)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) * 6 // 10])
    return p


def corrupt(tmp: Path) -> Path:
    p = write_recording(tmp / "corrupt.bag", _frames(), intrinsics=K)
    data = bytearray(p.read_bytes())
    data[13:4096] = np.random.default_rng(3).integers(0, 256, 4096 - 13, dtype=np.uint8).tobytes()
    p.write_bytes(bytes(data))
    return p


def not_a_bag(tmp: Path) -> Path:
    p = tmp / "notes.bag"
    p.write_text("not a bag\n")
    return p


def truncated_mcap(tmp: Path) -> Path:
    p = write_recording(tmp / "cut.mcap", _frames(), storage="mcap-ros1", intrinsics=K)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    return p


def corrupt_db3(tmp: Path) -> Path:
    folder = write_recording(tmp / "ros2", _frames(), storage="sqlite3", intrinsics=K)
    db = next(folder.glob("*.db3"))
    db.write_bytes(b"garbage" * 100)
    return folder


def no_depth(tmp: Path) -> Path:
    p = tmp / "colour_only.bag"
    ts = typestore_for(1)
    with Writer1(p) as w:
        conn = w.add_connection("/camera/color/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        for i, rgb in enumerate(colours(2)):
            msg = image_msg(ts, 1, 1000 + i, rgb, "rgb8")
            w.write(conn, 1000 + i, bytes(ts.serialize_ros1(msg, "sensor_msgs/msg/Image")))
    return p


def unknown_encoding(tmp: Path) -> Path:
    return write_recording(tmp / "yuv.bag", _frames(2), encoding="yuv422", intrinsics=K)


def size_change(tmp: Path) -> Path:
    frames = _frames(3)
    frames[2] = frames[2][:24, :32].copy()
    return write_recording(tmp / "resized.bag", frames, intrinsics=K)


def no_camera_info(tmp: Path) -> Path:
    return write_recording(tmp / "noinfo.bag", _frames(2), camera_info=False)


def empty(tmp: Path) -> Path:
    p = tmp / "empty.bag"
    with Writer1(p):
        pass
    return p


def empty_depth_topic(tmp: Path) -> Path:
    p = tmp / "empty_topic.bag"
    with Writer1(p) as w:
        w.add_connection("/camera/depth/image_rect_raw", "sensor_msgs/msg/Image", typestore=typestore_for(1))
    return p


def two_depth_streams(tmp: Path) -> Path:
    ts = typestore_for(1)
    q = tmp / "two_streams.bag"
    with Writer1(q) as w:
        for topic in ("/camera/depth/image_rect_raw", "/camera/aligned_depth_to_color/image_raw"):
            conn = w.add_connection(topic, "sensor_msgs/msg/Image", typestore=ts)
            msg = image_msg(ts, 1, 1000, _frames(1)[0], "16UC1")
            w.write(conn, 1000, bytes(ts.serialize_ros1(msg, "sensor_msgs/msg/Image")))
    return q


CASES: list[tuple[Callable[[Path], Path], str]] = [
    (truncated, "unreadable or corrupt"),
    (corrupt, "unreadable or corrupt"),
    (not_a_bag, "not a ROS bag, MCAP or realsense-viewer recording (starts with text)"),
    (truncated_mcap, "unreadable or corrupt"),
    (corrupt_db3, "unreadable or corrupt"),
    (no_depth, "no depth stream found"),
    (unknown_encoding, "unsupported depth encoding 'yuv422'"),
    (size_change, "size changes mid-recording"),  # under --bad-frames fail (skip leaves the frame out)
    (no_camera_info, "give --intrinsics"),
    (empty, "recording is empty"),
    (empty_depth_topic, "recording is empty"),
    (two_depth_streams, "pick one with --depth-topic"),
]


@pytest.fixture
def populated(tmp_path: Path) -> Path:
    store = small_store(tmp_path / "s.zarr")
    ingest_recording(store, write_recording(tmp_path / "good.bag", _frames(2), intrinsics=K))
    return tmp_path / "s.zarr"


@pytest.mark.parametrize(("make", "message"), CASES, ids=[c[0].__name__ for c in CASES])
def test_bad_input_one_line_store_unchanged(
    tmp_path: Path, populated: Path, make: Callable[[Path], Path], message: str
) -> None:
    bad = make(tmp_path)
    before = tree_digest(populated)
    store = open_store(populated, "a")
    fail = make is size_change
    with pytest.raises(IngestError) as info:
        ingest_recording(store, bad, IngestOptions(bad_frames="fail" if fail else "skip"))
    text = str(info.value)
    assert text.startswith(str(bad)) and message in text and "\n" not in text
    assert tree_digest(populated) == before
    flags = ["--bad-frames", "fail"] if fail else []
    r = runner.invoke(app, ["ingest", "realsense", str(populated), str(bad), *flags])
    assert r.exit_code == 2, r.output
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(bad) in lines[0], r.output
    assert "Traceback" not in r.output
    assert tree_digest(populated) == before


def test_two_streams_pick_one_and_intrinsics_flag(tmp_path: Path) -> None:
    store = small_store(tmp_path / "s.zarr")
    aligned = "/camera/aligned_depth_to_color/image_raw"
    opts = IngestOptions(depth_topic=aligned, intrinsics=Intrinsics(*K))
    r = ingest_recording(store, two_depth_streams(tmp_path), opts)
    extra = store.shard(r.shard_id).extra
    assert extra["depth_topic"] == aligned and extra["intrinsics_from"] == "flag"
    with pytest.raises(IngestError, match="no topic '/nope' for --depth-topic"):
        ingest_recording(store, no_camera_info(tmp_path), IngestOptions(depth_topic="/nope"))


def test_options_are_checked(tmp_path: Path) -> None:
    store = small_store(tmp_path / "s.zarr")
    bag = write_recording(tmp_path / "r.bag", _frames(1), intrinsics=K)
    for opts in (IngestOptions(every=0), IngestOptions(max_frames=0), IngestOptions(depth_units_m=-1.0)):
        with pytest.raises(ValueError):
            ingest_recording(store, bag, opts)
    r = runner.invoke(app, ["ingest", "realsense", str(tmp_path / "s.zarr"), str(bag), "--intrinsics", "1,2,3"])
    assert r.exit_code == 2 and "--intrinsics" in r.output
    r = runner.invoke(app, ["ingest", "realsense", str(tmp_path / "s.zarr"), str(bag), "--bad-frames", "maybe"])
    assert r.exit_code == 2 and "--bad-frames must be skip or fail, got 'maybe'" in r.output


def test_cli_ingests_and_a_failed_run_creates_no_store(tmp_path: Path) -> None:
    bag = write_recording(tmp_path / "r.bag", _frames(3), intrinsics=K, color=colours(3))
    store = tmp_path / "new.zarr"
    r = runner.invoke(app, ["ingest", "realsense", str(store), str(bag), "--every", "2"])
    assert r.exit_code == 0, r.output
    assert "2 frames, 2 with colour" in r.output
    r = runner.invoke(app, ["ingest", "realsense", str(store), str(bag)])
    assert r.exit_code == 0 and "skipped" in r.output
    r = runner.invoke(app, ["ingest", "realsense", str(tmp_path / "other.zarr"), str(empty(tmp_path))])
    assert r.exit_code == 2 and not (tmp_path / "other.zarr").exists()
