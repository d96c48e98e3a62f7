"""Known frames and the values an ingest of them must produce."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from depthkit.geometry import Intrinsics, fit_frame, fit_image, fit_intrinsics
from depthkit.store import Store, create_store

SRC_H, SRC_W = 48, 64
STORE_HW = (27, 48)
K = (40.0, 41.0, 31.5, 23.5)
START = 1_700_000_000_000_000_000
PERIOD = round(1e9 / 30.0)


def small_store(path: Path) -> Store:
    return create_store(path, height=STORE_HW[0], width=STORE_HW[1], max_depth_m=10.0)


def depth_metres(n: int, seed: int = 0) -> list[np.ndarray]:
    """Depth in metres with holes (0) and a patch beyond the store's 10 m range."""
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        d = rng.uniform(0.4, 8.0, (SRC_H, SRC_W)).astype(np.float32)
        d[rng.random(d.shape) < 0.1] = 0.0
        d[10:12, :] = 0.0  # two invalid rows inside the crop
        d[20:24, 40:48] = 12.0 + 0.5 * i  # beyond the sensor range
        frames.append(np.round(d, 3))
    return frames


def as_units(frames: list[np.ndarray], units: float) -> list[np.ndarray]:
    return [np.round(f / units).astype(np.uint16) for f in frames]


def colours(n: int) -> list[np.ndarray]:
    out = []
    for i in range(n):
        rgb = np.zeros((SRC_H, SRC_W, 3), np.uint8)
        rgb[..., 0] = 10 * (i + 1)
        rgb[..., 1] = np.arange(SRC_W, dtype=np.uint8)[None, :]
        rgb[..., 2] = np.arange(SRC_H, dtype=np.uint8)[:, None]
        out.append(rgb)
    return out


def expected_depth(frame_m: np.ndarray, max_depth: float = 10.0, far: str = "clip") -> tuple[np.ndarray, np.ndarray]:
    """(depth in m, valid) the store must hold for a source frame in metres: beyond `max_depth`
    clipped to it and valid (``far="clip"``, the default) or invalid."""
    fitted = fit_frame(frame_m, Intrinsics(*K), STORE_HW).depth_m
    valid = (fitted > 0) & ((fitted <= max_depth) | (far == "clip"))
    return np.where(valid, np.minimum(fitted, max_depth), 0.0), valid


def expected_intrinsics() -> Intrinsics:
    return fit_intrinsics(Intrinsics(*K), (SRC_H, SRC_W), STORE_HW)


def expected_colour(rgb: np.ndarray) -> np.ndarray:
    return fit_image(rgb, STORE_HW)


def damage_chunk(bag: Path, holding: str, which: int, at: int) -> None:
    """Flip 20 bytes at `at` (negative: from its end) in the `which`-th chunk holding only `holding`."""
    from rosbags.rosbag1 import Reader

    with Reader(bag) as r:
        topic_of = {c.id: c.topic for c in r.connections}
        only = [ci for ci in r.chunk_infos if {topic_of[k] for k in ci.connection_counts} == {holding}]
        chunk = r.chunks[only[which].pos]
    data = bytearray(bag.read_bytes())
    start = chunk.datapos + (at if at >= 0 else chunk.datasize + at)
    data[start : start + 20] = bytes(b ^ 0xFF for b in data[start : start + 20])
    bag.write_bytes(bytes(data))


def damage_mcap_chunk(recording: Path, which: int, at: int = 0) -> Any:
    """Flip 20 bytes at `at` into the records of the `which`-th chunk (in file order) of an MCAP
    file, or of a ROS2 folder's one .mcap; the chunk's index entry."""
    from mcap.reader import make_reader

    path = recording if recording.is_file() else next(recording.glob("*.mcap"))
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunk = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)[which]
    data = bytearray(path.read_bytes())
    start = chunk.chunk_start_offset + chunk.chunk_length - chunk.compressed_size + at
    data[start : start + 20] = bytes(b ^ 0xFF for b in data[start : start + 20])
    path.write_bytes(bytes(data))
    return chunk
