"""A small file in the exact layout of ``nyu_depth_v2_labeled.mat``, for demos, tests and benchmarks.

Frames are full 480x640 and stored as MATLAB v7.3 does it: an HDF5 file behind a 512-byte
MATLAB header, arrays transposed, strings as object references to uint16 character arrays.
The picture is asymmetric so that a transposed or flipped reader shows: depth grows to the
right (1.5 -> 4.5 m) and a little downwards, and the colour encodes each pixel's source
position (R = column % 256, G = row % 256, B = column // 256 + 4 * (row // 256)).
Outside the valid region both depths hold 0.3 m of filler, nearer than anything real.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np

from depthkit.ingest.nyu.mat import HEIGHT, VALID_COLS, VALID_ROWS, WIDTH

__all__ = ["DEMO_CLASSES", "FILLER_M", "HOLE", "RAW_OFFSET_M", "decode_color", "demo_filled_depth", "write_demo_mat"]

DEMO_CLASSES = ("wall", "floor", "table", "pole", "lamp")
FILLER_M = 0.3
RAW_OFFSET_M = 0.01  # raw depth reads this much farther than the in-painted depth in the demo
HOLE = (slice(100, 160), slice(60, 140))  # missing raw depth (rows, columns)
UNLABELED = (slice(120, 180), slice(500, 600))
TABLE = (slice(300, 400), slice(250, 400), 1.2)
POLES = ((150, 3, 1.0, slice(60, 420)), (450, 6, 2.0, slice(100, 400)))  # column, width, depth, rows
_DEFAULT_SCENES = ("kitchen_0001", "office_0002", "bedroom_0003")


def demo_filled_depth() -> np.ndarray:
    """The demo's background depth (480x640, metres) before objects are drawn in."""
    yy, xx = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float32)
    return (1.5 + 3.0 * xx / (WIDTH - 1) + 0.5 * yy / (HEIGHT - 1)).astype(np.float32)


def decode_color(color: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(row, column) in the source frame of each demo colour."""
    c = color.astype(np.int64)
    return c[..., 1] + 256 * (c[..., 2] // 4), c[..., 0] + 256 * (c[..., 2] % 4)


def _frame(i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(filled, raw, rgb, labels, instances) of demo frame `i` in image orientation."""
    filled = demo_filled_depth()
    labels = np.ones((HEIGHT, WIDTH), np.uint16)  # wall
    inst = np.ones((HEIGHT, WIDTH), np.uint8)
    labels[400:, :] = 2  # floor
    rows, cols, d = TABLE
    filled[rows, cols] = d
    labels[rows, cols] = 3
    for k, (col, width, depth, prows) in enumerate(POLES, start=1):
        c = slice(col + 4 * i, col + 4 * i + width)
        filled[prows, c] = depth
        labels[prows, c] = 4
        inst[prows, c] = k
    labels[UNLABELED] = 0
    inst[UNLABELED] = 0
    raw = filled + np.float32(RAW_OFFSET_M)
    raw[HOLE] = 0.0
    outside = np.ones((HEIGHT, WIDTH), bool)
    outside[VALID_ROWS[0] : VALID_ROWS[1], VALID_COLS[0] : VALID_COLS[1]] = False
    filled[outside] = FILLER_M
    raw[outside] = FILLER_M
    labels[outside] = 0
    inst[outside] = 0
    yy, xx = np.mgrid[0:HEIGHT, 0:WIDTH]
    rgb = np.stack([xx % 256, yy % 256, xx // 256 + 4 * (yy // 256)], axis=-1).astype(np.uint8)
    return filled, raw, rgb, labels, inst


def _matlab_header() -> bytes:
    text = (
        f"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: {time.strftime('%a %b %d %H:%M:%S %Y')} "
        "HDF5 schema 1.00 ."
    ).encode("ascii")
    header = text.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02" + b"IM"
    return header.ljust(512, b"\x00")


def _char_refs(f: h5py.File, group: str, strings: Sequence[str]) -> np.ndarray:
    refs = np.empty((1, len(strings)), dtype=h5py.ref_dtype)
    grp = f.require_group("#refs#").require_group(group)
    for k, s in enumerate(strings):
        ds = grp.create_dataset(str(k), data=np.array([[ord(c)] for c in s], dtype=np.uint16).reshape(-1, 1))
        ds.attrs["MATLAB_class"] = np.bytes_("char")
        ds.attrs["MATLAB_int_decode"] = np.int32(2)
        refs[0, k] = ds.ref
    return refs


def write_demo_mat(
    path: str | os.PathLike[str],
    n_frames: int = 8,
    *,
    scenes: Sequence[str] | None = None,
    compression: str | None = "gzip",
) -> Path:
    """Write `n_frames` demo frames in the v7.3 layout of the NYU labeled file; returns the path.

    Scenes default to runs of three frames named like NYU's (``kitchen_0001``, ...). Poles
    move 4 pixels to the right per frame.
    """
    if n_frames < 1:
        raise ValueError("n_frames must be at least 1")
    if scenes is None:
        scenes = [
            _DEFAULT_SCENES[(i // 3) % len(_DEFAULT_SCENES)] + ("" if i < 9 else f"_{i // 9}") for i in range(n_frames)
        ]
    if len(scenes) != n_frames:
        raise ValueError(f"{len(scenes)} scene names for {n_frames} frames")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    opts: dict[str, object] = {"compression": compression} if compression else {}
    if compression == "gzip":
        opts["compression_opts"] = 3
    with h5py.File(out, "w", userblock_size=512, libver="earliest") as f:
        n = n_frames
        planes = {
            "depths": f.create_dataset("depths", (n, WIDTH, HEIGHT), np.float32, chunks=(1, WIDTH, HEIGHT), **opts),
            "rawDepths": f.create_dataset(
                "rawDepths", (n, WIDTH, HEIGHT), np.float32, chunks=(1, WIDTH, HEIGHT), **opts
            ),
            "images": f.create_dataset("images", (n, 3, WIDTH, HEIGHT), np.uint8, chunks=(1, 3, WIDTH, HEIGHT), **opts),
            "labels": f.create_dataset("labels", (n, WIDTH, HEIGHT), np.uint16, chunks=(1, WIDTH, HEIGHT), **opts),
            "instances": f.create_dataset("instances", (n, WIDTH, HEIGHT), np.uint8, chunks=(1, WIDTH, HEIGHT), **opts),
        }
        for i in range(n):
            filled, raw, rgb, labels, inst = _frame(i)
            planes["depths"][i] = filled.T
            planes["rawDepths"][i] = raw.T
            planes["images"][i] = rgb.transpose(2, 1, 0)
            planes["labels"][i] = labels.T
            planes["instances"][i] = inst.T
        for name, ds in planes.items():
            ds.attrs["MATLAB_class"] = np.bytes_(
                "uint8" if name in ("images", "instances") else "uint16" if name == "labels" else "single"
            )
        for key, strings in (
            ("names", DEMO_CLASSES),
            ("scenes", scenes),
            ("sceneTypes", [s.rsplit("_", 1)[0] for s in scenes]),
        ):
            ds = f.create_dataset(key, data=_char_refs(f, key, strings))
            ds.attrs["MATLAB_class"] = np.bytes_("cell")
    with open(out, "r+b") as fh:
        fh.write(_matlab_header())
    return out
