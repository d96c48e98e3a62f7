"""Line charts drawn with OpenCV (loss curves), no plotting library needed."""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from depthkit.viz import save_png

__all__ = ["line_chart", "save_line_chart"]

_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189)]


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def line_chart(
    series: Mapping[str, Sequence[float]],
    *,
    x: Sequence[float] | None = None,
    title: str = "",
    xlabel: str = "epoch",
    size: tuple[int, int] = (360, 560),
    log_y: bool = False,
) -> np.ndarray:
    """An RGB image with one line per series (NaNs skipped), axes with min/max ticks and a legend."""
    h, w = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 70, 20, 30, 40
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(img, title, (left, 20), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    n = max((len(v) for v in series.values()), default=0)
    xs = list(x) if x is not None else list(range(1, n + 1))

    def tf(v: float) -> float:
        return math.log10(v) if log_y else v

    values = [tf(v) for vs in series.values() for v in vs if math.isfinite(v) and (v > 0 or not log_y)]
    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    if not values or not xs:
        return img
    lo, hi = min(values), max(values)
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5, hi + 0.5
    x0, x1 = min(xs), max(xs)
    if x1 == x0:
        x0, x1 = x0 - 0.5, x1 + 0.5

    def px(xv: float, yv: float) -> tuple[int, int]:
        u = left + (xv - x0) / (x1 - x0) * (w - left - right)
        v = h - bottom - (yv - lo) / (hi - lo) * (h - top - bottom)
        return round(u), round(v)

    for label, yv in ((lo, lo), (hi, hi)):
        shown = 10**label if log_y else label
        cv2.putText(img, _fmt(shown), (4, px(x0, yv)[1] + 4), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, _fmt(x0), (left - 5, h - bottom + 15), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, _fmt(x1), (w - right - 25, h - bottom + 15), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, (w // 2 - 20, h - 10), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    for k, (name, vs) in enumerate(series.items()):
        colour = _COLOURS[k % len(_COLOURS)]
        pts = [px(xv, tf(v)) for xv, v in zip(xs, vs, strict=False) if math.isfinite(v) and (v > 0 or not log_y)]
        for a, b in itertools.pairwise(pts):
            cv2.line(img, a, b, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, p, 3, colour, -1, cv2.LINE_AA)
        ly = top + 15 + 16 * k
        cv2.line(img, (w - right - 130, ly - 4), (w - right - 110, ly - 4), colour, 2)
        cv2.putText(img, name, (w - right - 105, ly), font, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def save_line_chart(path: str | Path, series: Mapping[str, Sequence[float]], **kwargs: object) -> Path:
    return save_png(path, line_chart(series, **kwargs))  # type: ignore[arg-type]
