"""Bringing frames of any size to the store's size, keeping intrinsics and thin obstacles.

One function, `fit_frame`, serves every ingester. It centre-crops to the store's aspect
ratio (``fit="crop"``) or scales each axis on its own (``fit="stretch"``, as the paper
resized 480x640 to 270x480), then resamples. The default resampling, ``"mindepth"``, gives
each output pixel the closest valid depth within its source footprint; the footprints
partition the source image, so every source pixel is seen by exactly one output pixel and a
one-pixel-wide rod cannot vanish when shrinking. Instances and colour follow the chosen
source pixel.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

__all__ = ["Fit", "FittedFrame", "Intrinsics", "Resample", "fit_depth", "fit_frame", "fit_image", "fit_intrinsics"]

Fit = Literal["crop", "stretch"]
Resample = Literal["mindepth", "nearest"]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (pixel centres at integer coordinates)."""

    fx: float
    fy: float
    cx: float
    cy: float

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Intrinsics:
        return cls(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]))

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> Intrinsics:
        f = width / (2.0 * np.tan(np.radians(hfov_deg) / 2.0))
        return cls(f, f, (width - 1) / 2.0, (height - 1) / 2.0)


@dataclass(frozen=True)
class FittedFrame:
    depth_m: np.ndarray  # (H, W) float32, 0 where invalid
    valid: np.ndarray  # (H, W) bool
    instances: np.ndarray | None
    color: np.ndarray | None
    intrinsics: Intrinsics


def _crop_box(src_h: int, src_w: int, out_h: int, out_w: int, fit: Fit) -> tuple[int, int, int, int]:
    """(y0, x0, h, w) of the source region that maps onto the output."""
    if fit == "stretch":
        return 0, 0, src_h, src_w
    target = out_w / out_h
    if src_w / src_h > target:  # too wide: crop columns
        w = max(1, min(src_w, round(src_h * target)))
        return 0, (src_w - w) // 2, src_h, w
    h = max(1, min(src_h, round(src_w / target)))
    return (src_h - h) // 2, 0, h, src_w


def fit_intrinsics(intr: Intrinsics, src_hw: tuple[int, int], out_hw: tuple[int, int], fit: Fit = "crop") -> Intrinsics:
    """Intrinsics after `fit_frame` with the same arguments."""
    y0, x0, h, w = _crop_box(*src_hw, *out_hw, fit)
    sy, sx = out_hw[0] / h, out_hw[1] / w
    return Intrinsics(
        fx=intr.fx * sx,
        fy=intr.fy * sy,
        cx=(intr.cx - x0 + 0.5) * sx - 0.5,
        cy=(intr.cy - y0 + 0.5) * sy - 0.5,
    )


def _bounds(n_src: int, n_out: int) -> np.ndarray:
    """Start index of each output pixel's footprint; footprints partition the source."""
    return np.floor(np.arange(n_out) * (n_src / n_out)).astype(np.intp)


def _centres(n_src: int, n_out: int) -> np.ndarray:
    return np.minimum(np.floor((np.arange(n_out) + 0.5) * (n_src / n_out)).astype(np.intp), n_src - 1)


def _min_footprints(a: np.ndarray, n_out: int, axis: int) -> np.ndarray:
    """Minimum over the footprints of `_bounds` along `axis` (as ``minimum.reduceat``, faster).

    The one thin-preserving kernel: `fit_frame` runs it on packed (depth, index) keys,
    `fit_depth` on raw sensor values. Footprints are short when shrinking, so one strided
    minimum per footprint offset beats ``reduceat``'s per-segment loop by an order of magnitude.
    """
    n = a.shape[axis]
    starts = _bounds(n, n_out)
    sizes = np.diff(np.append(starts, n))
    view = a if axis == 0 else a.T
    out = view[starts]
    for j in range(1, int(sizes.max())):
        longer = np.flatnonzero(sizes > j)
        out[longer] = np.minimum(out[longer], view[starts[longer] + j])
    return out if axis == 0 else np.ascontiguousarray(out.T)


def _nearest_grid(h: int, w: int, out_h: int, out_w: int) -> tuple[np.ndarray, np.ndarray]:
    """Source row and column of each output pixel's footprint centre (``resample="nearest"``)."""
    return np.meshgrid(_centres(h, out_h), _centres(w, out_w), indexing="ij")


def _footprint_min(keys: np.ndarray, out_h: int, out_w: int) -> np.ndarray:
    """Per output pixel, the smallest key of its source footprint (nearest pixel when enlarging)."""
    h, w = keys.shape
    keys = _min_footprints(keys, out_h, axis=0) if out_h <= h else keys[_centres(h, out_h)]
    return _min_footprints(keys, out_w, axis=1) if out_w <= w else keys[:, _centres(w, out_w)]


def _argmin_depth(depth: np.ndarray, out_h: int, out_w: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat source index and depth of the closest valid pixel per output footprint.

    Keys pack the float32 depth bits (which order like the values for non-negative floats)
    above the flat source index, so the footprint minimum per axis finds the argmin.
    """
    h, w = depth.shape
    d = np.where(depth > 0, depth, np.inf).astype(np.float32)
    keys = d.view(np.uint32).astype(np.uint64) << np.uint64(32)
    keys |= np.arange(h * w, dtype=np.uint64).reshape(h, w)
    keys = _footprint_min(keys, out_h, out_w)
    index = (keys & np.uint64(0xFFFFFFFF)).astype(np.intp)
    best = (keys >> np.uint64(32)).astype(np.uint32).view(np.float32)
    return index, best


def fit_frame(
    depth_m: np.ndarray,
    intrinsics: Intrinsics,
    out_hw: tuple[int, int],
    *,
    valid: np.ndarray | None = None,
    instances: np.ndarray | None = None,
    color: np.ndarray | None = None,
    fit: Fit = "crop",
    resample: Resample = "mindepth",
) -> FittedFrame:
    """Crop/scale one frame to `out_hw`; invalid pixels are those with depth <= 0, NaN or inf."""
    if depth_m.ndim != 2:
        raise ValueError(f"depth must be 2-D, got shape {depth_m.shape}")
    src_h, src_w = depth_m.shape
    out_h, out_w = out_hw
    depth = np.asarray(depth_m, dtype=np.float32)
    ok = np.isfinite(depth) & (depth > 0)
    if valid is not None:
        ok &= valid
    depth = np.where(ok, depth, 0.0).astype(np.float32)
    y0, x0, h, w = _crop_box(src_h, src_w, out_h, out_w, fit)
    crop = (slice(y0, y0 + h), slice(x0, x0 + w))
    depth = depth[crop]
    if resample == "mindepth":
        index, best = _argmin_depth(depth, out_h, out_w)
        out_depth = np.where(np.isfinite(best), best, 0.0).astype(np.float32)
        rows, cols = np.divmod(index, w)
    elif resample == "nearest":
        rows, cols = _nearest_grid(h, w, out_h, out_w)
        out_depth = depth[rows, cols]
    else:
        raise ValueError(f"unknown resampling {resample!r}")
    out_inst = instances[crop][rows, cols] if instances is not None else None
    out_color = color[crop][rows, cols] if color is not None else None
    out_valid = out_depth > 0
    if out_inst is not None:
        out_inst = np.where(out_valid, out_inst, 0).astype(np.uint16)
    return FittedFrame(
        depth_m=out_depth,
        valid=out_valid,
        instances=out_inst,
        color=out_color,
        intrinsics=fit_intrinsics(intrinsics, (src_h, src_w), out_hw, fit),
    )


def fit_depth(depth: np.ndarray, out_hw: tuple[int, int], *, fit: Fit = "crop") -> np.ndarray:
    """Closest valid depth per output footprint, as `fit_frame` with ``resample="mindepth"``.

    Depth only (no instances or colour to follow), in the input's own dtype and units, so
    that raw sensor integers can be reduced before they are scaled to metres. Invalid
    input is 0 (integers) or <= 0, NaN and inf (floats); invalid output is 0.
    """
    if depth.ndim != 2:
        raise ValueError(f"depth must be 2-D, got shape {depth.shape}")
    src_h, src_w = depth.shape
    out_h, out_w = out_hw
    y0, x0, h, w = _crop_box(src_h, src_w, out_h, out_w, fit)
    crop = depth[y0 : y0 + h, x0 : x0 + w]
    if np.issubdtype(crop.dtype, np.unsignedinteger):
        keys = crop - crop.dtype.type(1)  # 0 wraps to the largest value and loses every minimum
    else:
        with np.errstate(invalid="ignore"):
            keys = np.where(np.isfinite(crop) & (crop > 0), crop, np.inf).astype(crop.dtype)
    keys = _footprint_min(keys, out_h, out_w)
    if np.issubdtype(keys.dtype, np.unsignedinteger):
        return keys + keys.dtype.type(1)
    return np.where(np.isfinite(keys), keys, 0).astype(keys.dtype)


def fit_image(image: np.ndarray, out_hw: tuple[int, int], *, fit: Fit = "crop") -> np.ndarray:
    """An (H, W[, C]) image without depth of its own (colour of another camera) fitted to `out_hw`.

    `fit_frame`'s crop box and its ``resample="nearest"`` rule: with no depth to choose a
    pixel by, each output pixel takes its footprint's centre.
    """
    src_h, src_w = image.shape[:2]
    out_h, out_w = out_hw
    y0, x0, h, w = _crop_box(src_h, src_w, out_h, out_w, fit)
    rows, cols = _nearest_grid(h, w, out_h, out_w)
    return image[y0 + rows, x0 + cols]
