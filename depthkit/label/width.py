"""Cross-section of an instance mask in metres.

The width in pixels is twice the largest inscribed radius of the mask, from a Euclidean
distance transform. cv2 measures distances between pixel centres, and a mask's edge lies
half a pixel before the first pixel outside it. On the mask upsampled 2x, the largest
distance counted in half pixels equals the width in whole pixels of a straight band of any
whole number of pixels, odd or even (a one-pixel line is one pixel wide), so that is the
width used. Metres follow from the pinhole model at the mask's median depth:
width_m = width_px * median depth / fx.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = ["in_range", "measure_width_m", "measure_width_px"]


def in_range(depth_m: np.ndarray, max_depth_m: float | None = None) -> np.ndarray:
    """Pixels with a usable depth: positive, finite and, when given, within the sensor range."""
    ok = np.isfinite(depth_m) & (depth_m > 0)
    if max_depth_m is not None:
        ok &= depth_m <= max_depth_m
    return ok


def measure_width_px(mask: np.ndarray) -> float:
    """Twice the largest inscribed radius of `mask` in pixels (0 for an empty mask).

    Outside the image counts as background: what is measured is the visible part, so a
    rod crossing the frame's edge at any angle keeps its width, and an object cut lengthwise
    by the edge is as wide as the strip that shows.
    """
    m = np.ascontiguousarray(mask, dtype=np.uint8)
    if not m.any():
        return 0.0
    up = cv2.resize(m, (2 * m.shape[1], 2 * m.shape[0]), interpolation=cv2.INTER_NEAREST)
    up = cv2.copyMakeBorder(up, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    dist = cv2.distanceTransform(up, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    # The exact distance is the root of a whole number of squared pixels; cv2's float32
    # result can differ in the last bit with how its threads split the image, so snap it.
    return math.sqrt(round(float(dist.max()) ** 2))


def measure_width_m(mask: np.ndarray, depth_m: np.ndarray, fx: float, *, max_depth_m: float | None = None) -> float:
    """Cross-section in metres of the mask's pixels that have depth within range; NaN if none do."""
    if mask.shape != depth_m.shape:
        raise ValueError(f"mask {mask.shape} and depth {depth_m.shape} differ in shape")
    keep = mask.astype(bool) & in_range(depth_m, max_depth_m)
    if not keep.any():
        return float("nan")
    z = float(np.median(depth_m[keep]))
    ys, xs = np.nonzero(keep)
    crop = keep[int(ys.min()) : int(ys.max()) + 1, int(xs.min()) : int(xs.max()) + 1]
    return measure_width_px(crop) * z / float(fx)
