"""Organised ``sensor_msgs/PointCloud2`` clouds as depth images.

Kinect, ZED and stereo drivers often record only an organised cloud (height > 1, one point
per pixel), in one of two axis conventions: an optical frame (z forward, x right, y down:
openni, realsense-ros, most stereo drivers) or a REP 103 body frame (x forward, y left, z
up: the ZED wrapper and others). The depth is the forward coordinate (NaN or <= 0: invalid),
so reading a body cloud as optical would store heights as depth. Which convention a topic
uses follows from its points, not from frame names: for a pinhole camera column u and row v
are affine in (lateral / forward, vertical / forward), optical u = fx * x/z + cx,
v = fy * y/z + cy, body u = fx * (-y/x) + cx, v = fy * (-z/x) + cy. Both are fitted by
least squares on the first usable cloud and the one with the smaller pixel residual (and
fx, fy > 0, forward > 0 for nearly all points) decides the topic; a cloud that fits
neither is not a camera's depth and is refused. The fit also gives the intrinsics where no
camera_info exists.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from depthkit.geometry import Intrinsics
from depthkit.ingest.errors import IngestError
from depthkit.ingest.ros import decode as dec
from depthkit.ingest.ros.reader import Recording

__all__ = [
    "AXES",
    "AXES_WORDS",
    "POINTCLOUD2",
    "CloudAxes",
    "CloudFit",
    "cloud_depth",
    "cloud_intrinsics",
    "cloud_xyz",
    "decode_cloud",
    "first_cloud_intrinsics",
    "fit_cloud",
]

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
_FLOAT_TYPES = {7: "f4", 8: "f8"}  # sensor_msgs/PointField FLOAT32, FLOAT64
_MAX_POINTS = 16384 * 16384
CloudAxes = Literal["optical", "body"]
AXES: tuple[CloudAxes, ...] = ("optical", "body")
AXES_WORDS: dict[str, str] = {"optical": "optical axes, z forward", "body": "body axes, x forward"}
_MIN_FORWARD = 0.95  # share of the finite, non-zero points in front of the camera in the right convention
# RMS pixel residual of a fit, as a share of the cloud's larger side. A distorted lens's cloud
# (one point per raw pixel on its undistorted ray) misses a pinhole grid by about 0.3-2 % of
# the side for radial k1 from -0.2 to 0.6 at a 64 deg field of view; scattered points by a third.
_MAX_RESIDUAL = 0.1
_FIT_TRIES = 3  # clouds with enough points that fit neither convention before the topic is refused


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


def _axes(x: np.ndarray, y: np.ndarray, z: np.ndarray, axes: CloudAxes) -> tuple[np.ndarray, ...]:
    """(forward, right, down) of the points in the convention `axes`."""
    return (z, x, y) if axes == "optical" else (x, -y, -z)


def cloud_depth(x: np.ndarray, y: np.ndarray, z: np.ndarray, axes: CloudAxes) -> np.ndarray:
    """Depth in metres (NaN invalid): the forward coordinate of `axes` where finite and > 0."""
    forward = _axes(x, y, z, axes)[0]
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(forward) & (forward > 0), forward, np.float32(np.nan)).astype(np.float32)


def decode_cloud(
    rec: Recording, raw: bytes | memoryview, axes: CloudAxes | None
) -> tuple[int, np.ndarray, str, float | None]:
    """(header stamp, depth in metres (NaN invalid), encoding, units) of one cloud in the topic's `axes`."""
    try:
        msg = rec.deserialize(raw, POINTCLOUD2)
    except IngestError as exc:
        raise dec.DecodeError(str(exc).split(": ", 1)[-1]) from None
    x, y, z = cloud_xyz(msg)
    if axes is None:
        raise dec.DecodeError("point cloud axes unknown: no cloud of the topic has enough valid points to fit a camera")
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec), cloud_depth(x, y, z, axes), "pointcloud2", None


@dataclass(frozen=True)
class CloudFit:
    """A pinhole camera fitted to an organised cloud in one axis convention."""

    axes: CloudAxes
    intrinsics: Intrinsics
    residual_px: float  # RMS distance between the pixels and the projected points
    size: tuple[int, int]  # (height, width) of the cloud


_TOO_FEW = "too few valid points"


def _spans(mask: np.ndarray) -> bool:
    """Whether the points of `mask` lie on at least two rows and two columns (enough to fit)."""
    return int(np.count_nonzero(mask.any(axis=0))) >= 2 and int(np.count_nonzero(mask.any(axis=1))) >= 2


def _fit(x: np.ndarray, y: np.ndarray, z: np.ndarray, axes: CloudAxes) -> tuple[Intrinsics, float] | str:
    """Least-squares intrinsics in `axes` and their RMS pixel residual, or why they cannot be fitted."""
    forward, right, down = _axes(x, y, z, axes)
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & ((x != 0) | (y != 0) | (z != 0))
        ok = finite & (forward > 0)
    if not _spans(finite):
        return _TOO_FEW
    v, u = np.nonzero(ok)
    if len(u) < _MIN_FORWARD * int(np.count_nonzero(finite)) or not _spans(ok):
        return f"{len(u) / np.count_nonzero(finite):.0%} of the points in front"
    f = forward[ok].astype(np.float64)
    a, b = right[ok].astype(np.float64) / f, down[ok].astype(np.float64) / f
    uf, vf = u.astype(np.float64), v.astype(np.float64)
    fx, cx = np.polyfit(a, uf, 1)
    fy, cy = np.polyfit(b, vf, 1)
    if not (fx > 0 and fy > 0):
        return f"fitted fx {fx:.3g}, fy {fy:.3g}, not both > 0"
    residual = float(np.sqrt(np.mean((uf - (fx * a + cx)) ** 2 + (vf - (fy * b + cy)) ** 2)))
    return Intrinsics(float(fx), float(fy), float(cx), float(cy)), residual


def fit_cloud(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> CloudFit | str:
    """The convention (and intrinsics) that fits the points best, else why neither does.

    A fit counts where forward > 0 for nearly all points, fx, fy > 0 and the RMS residual is
    under 10% of the cloud's larger side (a pinhole cloud fits to a fraction of a pixel;
    scattered points miss by a third of the image). Ties go to the optical convention.
    ``"too few valid points"`` where the cloud holds too little to tell.
    """
    size = (int(z.shape[0]), int(z.shape[1]))
    limit = _MAX_RESIDUAL * max(size)
    fits: list[CloudFit] = []
    why: list[str] = []
    for axes in AXES:
        found = _fit(x, y, z, axes)
        if isinstance(found, str):
            why.append(f"{axes}: {found}")
        elif found[1] > limit:
            why.append(f"{axes}: residual {found[1]:.1f} px")
        else:
            fits.append(CloudFit(axes, found[0], found[1], size))
    if fits:
        return min(fits, key=lambda c: c.residual_px)
    return _TOO_FEW if all(w.endswith(_TOO_FEW) for w in why) else "; ".join(why)


def cloud_intrinsics(x: np.ndarray, y: np.ndarray, z: np.ndarray, axes: CloudAxes = "optical") -> Intrinsics | None:
    """Pinhole intrinsics fitted to an organised cloud's points in `axes` (None where they cannot be)."""
    found = _fit(x, y, z, axes)
    return None if isinstance(found, str) else found[0]


def first_cloud_intrinsics(rec: Recording, topic: str) -> CloudFit | None:
    """Convention, intrinsics and size from the first cloud of `topic` that has enough valid points.

    None where no cloud of the topic is organised with enough valid points; a topic whose
    first such clouds fit neither convention raises IngestError naming the file.
    """
    failed: list[str] = []
    for _, _, raw in rec.messages([topic]):
        try:
            x, y, z = cloud_xyz(rec.deserialize(raw, POINTCLOUD2))
        except (dec.DecodeError, IngestError):
            continue
        fit = fit_cloud(x, y, z)
        if isinstance(fit, CloudFit):
            return fit
        if fit != _TOO_FEW:  # enough points, but no camera: no need to scan the whole topic
            failed.append(fit)
            if len(failed) >= _FIT_TRIES:
                break
    if failed:
        raise IngestError(
            f"{rec.path}: {topic}: point cloud fits no pinhole camera in optical (z forward) or body "
            f"(x forward) axes ({failed[0]}); not a depth image"
        )
    return None
