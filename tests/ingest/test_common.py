from __future__ import annotations

import numpy as np

from depthkit.ingest.common import only_readings, valid_depth


def test_the_largest_value_of_the_depth_type_is_no_reading() -> None:
    raw = np.array([[0, 1, 1000, 65534, 65535]], np.uint16)
    assert valid_depth(raw).tolist() == [[False, True, True, True, False]]
    assert only_readings(raw).tolist() == [[0, 1, 1000, 65534, 0]]
    big = np.finfo(np.float32).max
    metres = np.array([[0.0, -1.0, np.nan, np.inf, big, 0.5, 9.0]], np.float32)
    assert valid_depth(metres).tolist() == [[False, False, False, False, False, True, True]]
    assert only_readings(metres).tolist() == [[0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 9.0]]


def test_readings_alone_are_returned_as_they_are() -> None:
    raw = np.array([[0, 5, 7]], np.uint16)
    assert only_readings(raw) is raw
