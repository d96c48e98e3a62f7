from __future__ import annotations

import struct
from typing import Literal

import numpy as np
import pytest

from depthkit.ingest.ros import decode as dec
from depthkit.samples import ros_messages as enc


def test_rvl_decodes_a_hand_built_stream() -> None:
    # [0, 0, 5, 5, 0]: zeros=2, nonzeros=2, zigzag(5)=10 -> nibbles A,1 ; zigzag(0)=0 ; zeros=1, nonzeros=0
    word = 0x22A10100
    out = dec.decode_rvl(struct.pack("<I", word), 5)
    assert out.tolist() == [0, 0, 5, 5, 0]


def test_rvl_round_trip_with_negative_deltas(rng: np.random.Generator) -> None:
    values = rng.integers(0, 65535, 5000).astype(np.uint16)
    values[rng.random(5000) < 0.3] = 0
    values[:7] = [0, 9, 3, 65535, 1, 0, 2]
    assert np.array_equal(dec.decode_rvl(enc.encode_rvl(values), len(values)), values)
    assert np.array_equal(dec.decode_rvl(enc.encode_rvl(np.zeros(10, np.uint16)), 10), np.zeros(10))
    with pytest.raises(dec.DecodeError):
        dec.decode_rvl(enc.encode_rvl(values)[:40], len(values))


def test_compressed_depth_32fc1_is_quantised_inverse_depth() -> None:
    a, b = 100.0 * 101.0, 1.0 - 100.0 * 101.0 / 10.0
    q = np.array([[0, 2000, 30000]], dtype=np.uint16)
    header = struct.pack("<iff", 0, a, b)
    body = struct.pack("<II", 3, 1) + enc.encode_rvl(q)
    msg = dec.CompressedMsg(0, "32FC1; compressedDepth rvl", memoryview(header + body))
    depth, encoding = dec.decode_compressed_depth(msg)
    assert encoding == "32FC1" and np.isnan(depth[0, 0])
    np.testing.assert_allclose(depth[0, 1:], [a / (2000 - b), a / (30000 - b)], rtol=1e-6)


def test_compressed_depth_format_without_method_means_png() -> None:
    raw = np.arange(12, dtype=np.uint16).reshape(3, 4) * 100
    _, data = enc.encode_compressed_depth(raw, "png")
    depth, encoding = dec.decode_compressed_depth(dec.CompressedMsg(0, "16UC1; compressedDepth", memoryview(data)))
    assert encoding == "16UC1" and np.array_equal(depth, raw)
    with pytest.raises(dec.DecodeError, match="12-byte header"):
        dec.decode_compressed_depth(dec.CompressedMsg(0, "16UC1; compressedDepth png", memoryview(data[:10])))


@pytest.mark.parametrize("version", [1, 2])
def test_image_parse_with_trailing_depth_units_and_big_endian(version: Literal[1, 2]) -> None:
    ts = enc.typestore_for(version)
    px = np.array([[1, 2, 3], [400, 500, 65535]], dtype=np.uint16)
    msg = enc.image_msg(ts, version, 5_000_000_123, px, "16UC1")
    image = "sensor_msgs/msg/Image"
    raw = bytes(ts.serialize_ros1(msg, image) if version == 1 else ts.serialize_cdr(msg, image))
    ser: Literal["ros1", "cdr"] = "ros1" if version == 1 else "cdr"
    img = dec.parse_image(raw, ser)
    assert img.stamp_ns == 5_000_000_123 and img.depth_units is None
    assert np.array_equal(dec.depth_raw(img), px)
    if version == 1:
        img = dec.parse_image(raw + struct.pack("<f", 0.0001), ser)
        assert img.depth_units == 0.0001 and np.array_equal(dec.depth_raw(img), px)
        msg.is_bigendian = 1
        msg.data = px.astype(">u2").view(np.uint8).ravel()
        swapped = dec.parse_image(bytes(ts.serialize_ros1(msg, image)), ser)
        assert swapped.is_bigendian and np.array_equal(dec.depth_raw(swapped), px)


def test_image_errors() -> None:
    ts = enc.typestore_for(1)
    msg = enc.image_msg(ts, 1, 0, np.zeros((2, 3), np.uint16), "16UC1")
    raw = bytes(ts.serialize_ros1(msg, "sensor_msgs/msg/Image"))
    with pytest.raises(dec.DecodeError):
        dec.parse_image(raw[:30], "ros1")
    msg.encoding = "bgr8"
    img = dec.parse_image(bytes(ts.serialize_ros1(msg, "sensor_msgs/msg/Image")), "ros1")
    with pytest.raises(dec.DecodeError, match="unsupported depth encoding 'bgr8'"):
        dec.depth_raw(img)
    msg.encoding = "16UC1"
    msg.height = 4  # claims more rows than it carries
    with pytest.raises(dec.DecodeError, match="needs"):
        dec.depth_raw(dec.parse_image(bytes(ts.serialize_ros1(msg, "sensor_msgs/msg/Image")), "ros1"))
