"""Organised ``sensor_msgs/PointCloud2`` clouds as depth images.

Kinect, ZED and stereo drivers often record only an organised cloud (height > 1, one point
per pixel). Its z is the depth along the optical axis (NaN or <= 0: invalid), and where no
camera_info exists the pinhole intrinsics follow from the points themselves: for a pinhole
camera column u = fx * x/z + cx and row v = fy * y/z + cy, fitted by least squares.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from depthkit.geometry import Intrinsics
from depthkit.ingest.errors import IngestError
from depthkit.ingest.ros import decode as dec
from depthkit.ingest.ros.reader import Recording

__all__ = ["POINTCLOUD2", "cloud_intrinsics", "cloud_xyz", "decode_cloud", "first_cloud_intrinsics"]

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
_FLOAT_TYPES = {7: "f4", 8: "f8"}  # sensor_msgs/PointField FLOAT32, FLOAT64
_MAX_POINTS = 16384 * 16384


def cloud_xyz(msg: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, z) as (height, width) float32 views of an organised cloud; raises DecodeError."""
    h, w = int(msg.height), int(msg.width)
    if h <= 1:
        raise dec.DecodeError(f"point cloud is not organised (height {h}, width {w}); only organised clouds are depth")
    if w < 1 or h * w > _MAX_POINTS:
        raise dec.DecodeError(f"point cloud of {w}x{h} points is not a plausible image")
    step, row = int(msg.point_step), int(msg.row_step)
    fields = {str(f.name): f for f in msg.fields}
    if not {"x", "y", "z"} <= set(fields):
        raise dec.DecodeError(f"point cloud has fields {sorted(fields)}, not x, y, z")
    formats = []
    for name in ("x", "y", "z"):
        f = fields[name]
        kind = _FLOAT_TYPES.get(int(f.datatype))
        if kind is None:
            raise dec.DecodeError(f"point cloud field {name} has datatype {int(f.datatype)}, not float32/float64")
        if int(f.offset) + int(kind[1]) > step:
            raise dec.DecodeError(f"point cloud field {name} at offset {int(f.offset)} exceeds point_step {step}")
        formats.append((">" if msg.is_bigendian else "<") + kind)
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < 1 or row < w * step or data.size < row * (h - 1) + w * step:
        raise dec.DecodeError(f"point cloud data holds {data.size} bytes, {w}x{h} points of {step} bytes need more")
    offsets = [int(fields[n].offset) for n in ("x", "y", "z")]
    dtype = np.dtype({"names": ["x", "y", "z"], "formats": formats, "offsets": offsets, "itemsize": step})
    points = np.ndarray((h, w), dtype=dtype, buffer=data, strides=(row, step))
    return tuple(points[n].astype(np.float32) for n in ("x", "y", "z"))  # type: ignore[return-value]


def decode_cloud(rec: Recording, raw: bytes | memoryview) -> tuple[int, np.ndarray, str, float | None]:
    """(header stamp, depth in metres (NaN invalid), encoding, units) of one cloud message."""
    try:
        msg = rec.deserialize(raw, POINTCLOUD2)
    except IngestError as exc:
        raise dec.DecodeError(str(exc).split(": ", 1)[-1]) from None
    _, _, z = cloud_xyz(msg)
    with np.errstate(invalid="ignore"):
        depth = np.where(np.isfinite(z) & (z > 0), z, np.float32(np.nan)).astype(np.float32)
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec), depth, "pointcloud2", None


def cloud_intrinsics(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> Intrinsics | None:
    """Pinhole intrinsics fitted to an organised cloud's points (None when too few valid points)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & (z > 0)
    v, u = np.nonzero(ok)
    if len(np.unique(u)) < 2 or len(np.unique(v)) < 2:
        return None
    a, b = (x[ok] / z[ok]).astype(np.float64), (y[ok] / z[ok]).astype(np.float64)
    fx, cx = np.polyfit(a, u.astype(np.float64), 1)
    fy, cy = np.polyfit(b, v.astype(np.float64), 1)
    if not (fx > 0 and fy > 0):
        return None
    return Intrinsics(float(fx), float(fy), float(cx), float(cy))


def first_cloud_intrinsics(rec: Recording, topic: str) -> tuple[Intrinsics, tuple[int, int]] | None:
    """Intrinsics (and cloud size) from the first cloud of `topic` that has enough valid points."""
    for _, _, raw in rec.messages([topic]):
        try:
            x, y, z = cloud_xyz(rec.deserialize(raw, POINTCLOUD2))
        except (dec.DecodeError, IngestError):
            continue
        k = cloud_intrinsics(x, y, z)
        if k is not None:
            return k, (int(z.shape[0]), int(z.shape[1]))
    return None
