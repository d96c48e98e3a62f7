"""Property-based fuzzing of the image decoders (RVL, PNG/JPEG, ROS1 and CDR Image).

Any bytes give an image or a `DecodeError`, nothing else (no cv2.error, no huge allocation).

Inputs are random bytes and mutations (flipped bytes, cuts, splices) of valid messages, so
that the fuzzer gets past the first length checks. Bounded to a few seconds in all by default.
"""

from __future__ import annotations

import contextlib
import os
import struct
from typing import Literal

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from depthkit.ingest.ros import decode as dec
from depthkit.ingest.ros.imagecheck import MAX_PIXELS
from depthkit.samples import ros_messages as enc

# DEPTHKIT_FUZZ_EXAMPLES=20000 for a long run
FUZZ = settings(
    max_examples=int(os.environ.get("DEPTHKIT_FUZZ_EXAMPLES", "100")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
_FRAME = np.zeros((12, 16), np.uint16)
_FRAME[3:7, 4:12] = np.arange(32, dtype=np.uint16).reshape(4, 8) * 97 + 400
_RVL = enc.encode_compressed_depth(_FRAME, "rvl")[1]
_PNG = enc.encode_compressed_depth(_FRAME, "png")[1]


@st.composite
def mutated(draw: st.DrawFn, seed: bytes) -> bytes:
    """`seed` with a few bytes overwritten, then perhaps cut short or extended."""
    data = bytearray(seed)
    for _ in range(draw(st.integers(0, 6))):
        data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    cut = draw(st.integers(0, len(data)))
    tail = draw(st.binary(max_size=16))
    return bytes(data[:cut]) + tail if draw(st.booleans()) else bytes(data) + tail


def _depth_or_decode_error(fmt: str, data: bytes) -> None:
    try:
        depth, encoding = dec.decode_compressed_depth(dec.CompressedMsg(0, fmt, memoryview(data)))
    except dec.DecodeError:
        return
    assert encoding in dec.DEPTH_ENCODINGS and depth.ndim == 2 and depth.size <= MAX_PIXELS


@FUZZ
@given(st.binary(max_size=256), st.integers(0, 5000))
def test_rvl_random_words(data: bytes, n: int) -> None:
    try:
        out = dec.decode_rvl(data, n)
    except dec.DecodeError:
        return
    assert out.dtype == np.uint16 and out.shape == (n,)


@FUZZ
@given(st.lists(st.integers(0, 65535) | st.just(0), max_size=400))
def test_rvl_round_trip(values: list[int]) -> None:
    arr = np.asarray(values, dtype=np.uint16)
    np.testing.assert_array_equal(dec.decode_rvl(enc.encode_rvl(arr), len(arr)), arr)


@FUZZ
@given(mutated(_RVL) | st.binary(max_size=64).map(lambda b: _RVL[:12] + struct.pack("<II", 16, 12) + b))
def test_compressed_depth_rvl(data: bytes) -> None:
    _depth_or_decode_error("16UC1; compressedDepth rvl", data)


@FUZZ
@given(mutated(_PNG) | st.binary(max_size=200).map(lambda b: _PNG[:12] + b"\x89PNG\r\n\x1a\n" + b))
def test_compressed_depth_png(data: bytes) -> None:
    _depth_or_decode_error("16UC1; compressedDepth png", data)


_JPEG = enc.encode_compressed_color(np.full((8, 16, 3), 90, np.uint8), "jpeg")[1]
_PNG_RGB = enc.encode_compressed_color(np.full((8, 16, 3), 90, np.uint8), "png")[1]


@FUZZ
@given(mutated(_JPEG) | mutated(_PNG_RGB) | st.binary(max_size=64))
def test_compressed_colour(data: bytes) -> None:
    try:
        rgb = dec.decode_compressed_color(dec.CompressedMsg(0, "rgb8; jpeg compressed bgr8", memoryview(data)))
    except dec.DecodeError:
        return
    assert rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.size <= 3 * MAX_PIXELS


def _image_bytes(version: Literal[1, 2], encoding: str) -> bytes:
    ts = enc.typestore_for(version)
    px = _FRAME if encoding != "rgb8" else np.zeros((4, 5, 3), np.uint8)
    msg = enc.image_msg(ts, version, 1_234_567_890, px, encoding)
    image = "sensor_msgs/msg/Image"
    return bytes(ts.serialize_ros1(msg, image) if version == 1 else ts.serialize_cdr(msg, image))


def _image_or_decode_error(raw: bytes, serialization: Literal["ros1", "cdr"]) -> None:
    try:
        img = dec.parse_image(raw, serialization)
        arr = dec.depth_raw(img) if img.encoding in dec.DEPTH_ENCODINGS else dec.color_rgb(img)
    except dec.DecodeError:
        return
    assert arr.shape[:2] == (img.height, img.width) and arr.nbytes <= 4 * len(raw)


@FUZZ
@given(mutated(_image_bytes(1, "16UC1")) | mutated(_image_bytes(1, "rgb8")) | st.binary(max_size=128))
def test_ros1_image(raw: bytes) -> None:
    _image_or_decode_error(raw, "ros1")


@FUZZ
@given(mutated(_image_bytes(2, "16UC1")) | mutated(_image_bytes(2, "rgb8")) | st.binary(max_size=128))
def test_cdr_image(raw: bytes) -> None:
    _image_or_decode_error(raw, "cdr")


@FUZZ
@given(st.binary(max_size=128), st.sampled_from(["ros1", "cdr"]))
def test_compressed_message_and_stamp(raw: bytes, serialization: Literal["ros1", "cdr"]) -> None:
    try:
        msg = dec.parse_compressed(raw, serialization)
    except dec.DecodeError:
        pass
    else:
        assert len(msg.data) <= len(raw)
    with contextlib.suppress(dec.DecodeError):
        dec.parse_stamp(raw, serialization)
