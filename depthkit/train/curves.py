"""Line charts (loss curves, validation metrics per horizon step) drawn with matplotlib.

Axes carry their labels, the legend sits outside the data (right of the axes) so that no
curve hides under it, and the PNG's metadata says what the chart is (`depthkit.figures`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from depthkit.figures import FONT_SIZE, new_figure, save_figure

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["line_chart", "line_figure", "save_line_chart"]

CHART_SIZE = (400, 720)  # (height, width) in pixels


def line_figure(
    series: Mapping[str, Sequence[float]],
    *,
    x: Sequence[float] | None = None,
    title: str = "",
    xlabel: str = "epoch",
    ylabel: str = "",
    size: tuple[int, int] = CHART_SIZE,
    log_y: bool = False,
) -> Figure:
    """One line per series over `x` (default 1, 2, ...); NaNs (and with `log_y` values <= 0)
    are skipped and the points either side joined, so a metric measured every few epochs
    still draws as a line."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    h, w = size
    fig = new_figure(w, h)
    ax = fig.add_subplot()
    n = max((len(v) for v in series.values()), default=0)
    xs = list(x) if x is not None else list(range(1, n + 1))
    drawn = 0
    for k, (name, values) in enumerate(series.items()):
        pts = [
            (xv, v)
            for xv, v in zip(xs, values, strict=False)
            if v is not None and math.isfinite(v) and (v > 0 or not log_y)
        ]
        colour = f"C{k % 10}"
        if pts:
            px, py = zip(*pts, strict=True)
            ax.plot(px, py, color=colour, linewidth=2, marker="o", markersize=4, label=name)
            drawn += 1
        else:
            ax.plot([], [], color=colour, linewidth=2, label=f"{name} (no values)")
    if log_y and drawn:
        ax.set_yscale("log")
        plain = FuncFormatter(lambda v, _pos: f"{v:.3g}")
        ax.yaxis.set_major_formatter(plain)
        finite = [v for vs in series.values() for v in vs if v is not None and math.isfinite(v) and v > 0]
        if max(finite) / min(finite) < 10:  # within a decade: label the minor ticks too
            ax.yaxis.set_minor_formatter(plain)
    if xs and all(float(v).is_integer() for v in xs):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if not drawn:
        ax.text(0.5, 0.5, "no values yet", transform=ax.transAxes, ha="center", va="center", fontsize=FONT_SIZE)
    ax.set_title(title, fontsize=FONT_SIZE + 2)
    ax.set_xlabel(xlabel, fontsize=FONT_SIZE)
    ax.set_ylabel(ylabel + (" (log scale)" if log_y and drawn else ""), fontsize=FONT_SIZE)
    ax.tick_params(labelsize=FONT_SIZE - 1)
    ax.grid(True, which="major", alpha=0.3)
    if series:
        fig.legend(loc="outside right upper", fontsize=FONT_SIZE - 1, frameon=False)
    return fig


def line_chart(series: Mapping[str, Sequence[float]], **kwargs: object) -> np.ndarray:
    """`line_figure` as an RGB uint8 image of `size` (height, width)."""
    fig = line_figure(series, **kwargs)  # type: ignore[arg-type]
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()  # type: ignore[attr-defined]


def save_line_chart(
    path: str | Path,
    series: Mapping[str, Sequence[float]],
    *,
    title: str,
    description: str = "",
    xlabel: str = "epoch",
    **kwargs: object,
) -> Path:
    """Write `line_figure` as a PNG whose Title is `title` (Description: which lines, against what)."""
    text = description or f"line chart: {', '.join(series)} against {xlabel}"
    fig = line_figure(series, title=title, xlabel=xlabel, **kwargs)  # type: ignore[arg-type]
    return save_figure(path, fig, title=title, description=text)
