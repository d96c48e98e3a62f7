"""Pictures and tables of a proposal score (`depthkit.label.score`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from depthkit.label.score import FrameScore, ScoreReport, Tally

__all__ = ["score_table", "write_score_pictures"]

# hits, misses, false alarms: green, red, orange, readable on the depth colours' dark grey
_COLORS = {"hit": (0.1, 0.85, 0.2), "miss": (0.95, 0.1, 0.1), "false alarm": (1.0, 0.65, 0.0)}


def _fmt(x: float) -> str:
    return "  -  " if np.isnan(x) else f"{x:5.2f}"


def _row(name: str, t: Tally) -> str:
    return (
        f"{name:<18} {t.instances:>9} {t.proposals:>9} {_fmt(t.precision):>9} {_fmt(t.recall):>9}"
        f" {_fmt(t.pixel_precision):>9} {_fmt(t.pixel_recall):>9}"
    )


def score_table(report: ScoreReport) -> str:
    """The score as text: one row per distance band of all groups, then one per group and band."""
    names = report.config.band_names()
    head = f"{'':<18} {'instances':>9} {'proposals':>9} {'inst. P':>9} {'inst. R':>9} {'pixel P':>9} {'pixel R':>9}"
    lines = [head, _row("all", report.band_total())]
    lines += [_row(f"  {names[b]}", report.band_total([b])) for b in range(len(names)) if _any(report, b)]
    for group in sorted(report.groups):
        lines.append(_row(group, report.band_total(group=group)))
        lines += [
            _row(f"  {names[b]}", report.band_total([b], group)) for b in range(len(names)) if _any(report, b, group)
        ]
    return "\n".join(lines)


def _any(report: ScoreReport, band: int, group: str | None = None) -> bool:
    t = report.band_total([band], group)
    return bool(t.instances or t.proposals)


def write_score_picture(path: Path, fs: FrameScore, title: str, max_depth_m: float) -> Path:
    """One frame: depth with a colour bar in metres, hits, misses and false alarms drawn over it."""
    from matplotlib.patches import Patch

    from depthkit.figures import add_depth_colorbar, new_figure, save_figure, show_depth

    h, w = fs.depth_m.shape
    fig = new_figure(max(720, w + 240), max(360, h + 130))
    ax = fig.add_subplot(1, 1, 1)
    image = show_depth(ax, fs.depth_m, max_depth_m)
    overlay = np.zeros((h, w, 4), np.float32)
    for name, mask in (("hit", fs.hit), ("miss", fs.miss), ("false alarm", fs.false_alarm)):
        overlay[mask] = (*_COLORS[name], 1.0)
    ax.imshow(overlay, interpolation="nearest")
    t = fs.total
    ax.set_title(
        f"{title}\n{t.found}/{t.instances} thin instances found, {t.proposals - t.correct} false alarms", fontsize=11
    )
    fig.legend(
        handles=[Patch(color=c, label=n) for n, c in _COLORS.items()],
        loc="outside lower center",
        ncol=3,
        fontsize=10,
        frameon=False,
    )
    add_depth_colorbar(fig, image, ax)
    return save_figure(
        path,
        fig,
        title=f"proposal score: {title}",
        description="thin-structure proposals against the true thin instances: "
        "green hits, red misses, orange false alarms",
    )


def write_score_pictures(report: ScoreReport, out: Path, max_depth_m: float) -> list[Path]:
    """One picture per frame kept in `report`, named by shard and frame."""
    noise = ", sensor noise" if report.config.sensor_noise else ""
    return [
        write_score_picture(out / f"{sid}-{frame:05d}.png", fs, f"{sid} frame {frame}{noise}", max_depth_m)
        for sid, frame, fs in report.pictures
    ]
