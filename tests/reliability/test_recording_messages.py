"""A file that is not a usable recording gets one line saying what it is and what is wrong.

No decoder's internals (a utf-8 codec error, a Python tuple), no ``--recover`` hint where
recovering cannot help, no pointer at a colour topic where the depth was cut away. Each case:
exit code 2, one line naming the file, the store byte for byte as it was.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from typer.testing import CliRunner

from cli.main import app
from depthkit.samples.ros import write_recording
from depthkit.samples.ros_messages import image_msg, typestore_for
from tests.conftest import tree_digest
from tests.ingest.ros.helpers import K, as_units, colours, depth_metres, small_store
from tests.reliability.helpers import error_line

runner = CliRunner()
IMAGE = "sensor_msgs/msg/Image"


def _ingest(store: Path, recording: Path, *flags: str) -> str:
    """The one error line of ``ingest realsense``, with the store left as it was."""
    before = tree_digest(store)
    line = error_line(runner.invoke(app, ["ingest", "realsense", str(store), str(recording), *flags]))
    assert tree_digest(store) == before
    return line


@pytest.fixture
def store(tmp_path: Path) -> Path:
    small_store(tmp_path / "s.zarr")
    return tmp_path / "s.zarr"


@pytest.mark.parametrize("flags", [(), ("--recover",)], ids=["plain", "recover"])
def test_a_png_named_bag_says_what_it_is(tmp_path: Path, store: Path, flags: tuple[str, ...]) -> None:
    png = tmp_path / "x.bag"
    _, data = cv2.imencode(".png", np.zeros((8, 8), np.uint8))
    png.write_bytes(data.tobytes())
    line = _ingest(store, png, *flags)
    assert line == f"error: {png}: not a ROS bag, MCAP or realsense-viewer recording (starts with a PNG signature)"


@pytest.mark.parametrize("flags", [(), ("--recover",)], ids=["plain", "recover"])
@pytest.mark.parametrize("name", ["x.bag", "x.mcap"])
def test_an_empty_file_is_an_empty_file(tmp_path: Path, store: Path, name: str, flags: tuple[str, ...]) -> None:
    empty = tmp_path / name
    empty.write_bytes(b"")
    assert _ingest(store, empty, *flags) == f"error: {empty}: empty file"


def test_a_cut_bag_gives_its_reason_as_words(tmp_path: Path, store: Path) -> None:
    bag = write_recording(tmp_path / "cut.bag", as_units(depth_metres(3), 0.001), intrinsics=K)
    data = bag.read_bytes()
    bag.write_bytes(data[: len(data) // 2])
    line = _ingest(store, bag)
    assert line.startswith(f"error: {bag}: unreadable or corrupt recording (Bag index looks damaged: ")
    assert "Header could not be read from file)" in line and "('" not in line and ",)" not in line
    assert line.endswith("if it was cut short, --recover reads what it holds")


def _colour_then_depth(path: Path) -> Path:
    """A ROS1 bag whose colour frames come before its first depth frame in the file."""
    ts = typestore_for(1)
    with Writer1(path) as w:
        colour = w.add_connection("/camera/color/image_raw", IMAGE, typestore=ts)
        for i, rgb in enumerate(colours(3)):
            w.write(colour, 1000 + i, bytes(ts.serialize_ros1(image_msg(ts, 1, 1000 + i, rgb, "rgb8"), IMAGE)))
        depth = w.add_connection("/camera/depth/image_rect_raw", IMAGE, typestore=ts)
        for i, frame in enumerate(as_units(depth_metres(2), 0.001)):
            w.write(depth, 2000 + i, bytes(ts.serialize_ros1(image_msg(ts, 1, 2000 + i, frame, "16UC1"), IMAGE)))
    return path


def test_a_recording_cut_before_its_first_depth_says_so(tmp_path: Path, store: Path) -> None:
    bag = _colour_then_depth(tmp_path / "early.bag")
    data = bytearray(bag.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at : at + 8] = bytes(8)  # as a power loss leaves it: no index
    cut = data.index(b"topic=/camera/depth/image_rect_raw") - 16  # inside the depth connection record
    bag.write_bytes(bytes(data[:cut]))
    assert "--recover" in _ingest(store, bag)
    line = _ingest(store, bag, "--recover")
    assert line == f"error: {bag}: cut before its first depth message (what is left holds /camera/color/image_raw)"
