"""Top-down pictures of episodes and flights: obstacles, the path, the collision point, camera frames.

The world's cross-section is rasterised (`top_down`) and drawn with matplotlib on axes in
metres (`draw_map`), the path over it (`draw_path`); `plot_episode` adds the camera frames
with a depth colour bar, `save_flight_picture` the course's section borders.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from depthkit.episodes.errors import EpisodeError
from depthkit.figures import FONT_SIZE, add_depth_colorbar, new_figure, save_figure, show_depth
from depthkit.sim.world import World
from depthkit.store import format as fmt
from depthkit.store.store import Store

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = ["draw_map", "draw_path", "draw_track", "plot_episode", "save_flight_picture", "top_down"]

PX_PER_M = 8
MAP_COLOURS = {"obstacle": (70, 70, 80), "thin obstacle": (240, 120, 0)}  # `top_down`'s paint
PATH_COLOUR = (30, 90, 220)


def top_down(
    world: World,
    height_m: float = 1.5,
    px_per_m: int = PX_PER_M,
    bounds: tuple[tuple[float, float], tuple[float, float]] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """An RGB map of the world's cross-section at `height_m` (thin obstacles in orange);
    returns (image, world-to-pixel affine 2x3)."""
    (x0, y0), (x1, y1) = bounds or ((world.bounds[0][0], world.bounds[0][1]), (world.bounds[1][0], world.bounds[1][1]))
    w, h = int((x1 - x0) * px_per_m), int((y1 - y0) * px_per_m)
    xs = x0 + (np.arange(w) + 0.5) / px_per_m
    ys = y1 - (np.arange(h) + 0.5) / px_per_m  # image rows go toward -y
    gx, gy = np.meshgrid(xs, ys)
    dist_hw = np.empty((h, w))
    inst_hw = np.empty((h, w), np.int64)
    # only what lies within a pixel matters: query in column tiles with a limit, so each tile
    # is checked against the obstacles near it alone (a 150 m course: seconds, not minutes)
    tile = max(1, 8 * px_per_m)
    for c in range(0, w, tile):
        sl = slice(c, c + tile)
        pts = np.stack([gx[:, sl].ravel(), gy[:, sl].ravel(), np.full(gx[:, sl].size, height_m)], axis=1)
        d, i = world.collision.query(pts, limit=1.0 / px_per_m)
        dist_hw[:, sl], inst_hw[:, sl] = d.reshape(h, -1), i.reshape(h, -1)
    dist, inst = dist_hw.ravel(), inst_hw.ravel()
    img = np.full((h, w, 3), 245, np.uint8)
    solid = (dist <= 0.5 / px_per_m).reshape(h, w)
    thin_ids = np.array([o.instance for o in world.objects if o.thin], dtype=np.int64)
    thin = solid & np.isin(inst.reshape(h, w), thin_ids)
    img[solid] = MAP_COLOURS["obstacle"]
    # thin obstacles are thinner than a map pixel: draw them one pixel wide at least
    near_thin = (dist <= 0.75 / px_per_m).reshape(h, w) & np.isin(inst.reshape(h, w), thin_ids)
    img[thin | near_thin] = MAP_COLOURS["thin obstacle"]
    affine = np.array([[px_per_m, 0, -x0 * px_per_m], [0, -px_per_m, y1 * px_per_m]], dtype=np.float64)
    return img, affine


def draw_track(
    img: np.ndarray, affine: np.ndarray, xy: np.ndarray, color: tuple[int, int, int], crash: np.ndarray | None = None
) -> np.ndarray:
    pts = (np.c_[xy, np.ones(len(xy))] @ affine.T).round().astype(np.int32)
    cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, color, 2, cv2.LINE_AA)
    cv2.circle(img, tuple(int(v) for v in pts[0]), 4, (0, 160, 0), -1)
    if crash is not None:
        c = (np.r_[crash, 1.0] @ affine.T).round().astype(int)
        cv2.drawMarker(img, (int(c[0]), int(c[1])), (220, 0, 0), cv2.MARKER_TILTED_CROSS, 14, 3)
    return img


def plot_episode(
    store: Store, out: str | Path, *, shard_id: str | None = None, episode: int = 0, frames: int = 4
) -> Path:
    """Write a PNG: the world from above with the episode's path, and camera frames along it."""
    ids = store.shard_ids(fmt.EPISODES)
    if not ids:
        raise EpisodeError(f"{store.path}: no episodes to plot")
    sid = shard_id or ids[0]
    shard = store.shard(sid, fmt.EPISODES)
    world_cfg = shard.extra.get("config", {}).get("world")
    name = shard.sequence
    from depthkit.sim.world import WorldConfig, generate_world

    world = generate_world(WorldConfig.from_dict(world_cfg), name=name)
    ep = np.asarray(shard.array("episode")[:])
    rows = np.flatnonzero(ep == episode)
    if not rows.size:
        raise EpisodeError(f"{store.path}/episodes/{sid}: no episode {episode}")
    pos = np.asarray(shard.array("position")[:])[rows]
    collided = np.asarray(shard.array("collided")[:])[rows]
    lo = pos[:, :2].min(axis=0) - 6
    hi = pos[:, :2].max(axis=0) + 6
    px_per_m = int(np.clip(720 / float((hi - lo).max()), 4, 40))
    picks = rows[np.unique(np.linspace(0, len(rows) - 1, min(frames, len(rows))).round().astype(int))]
    outcome = "collision" if collided[-1] else "timeout"
    title = f"{sid} episode {episode}: {len(rows)} steps, {outcome}"
    map_w = 900 - 190  # the legend's column takes the rest
    map_h = int(np.clip(map_w * float(hi[1] - lo[1]) / float(hi[0] - lo[0]), 220, 640))
    fig = new_figure(900, map_h + 110 + 200)
    rows_grid = fig.add_gridspec(2, 1, height_ratios=[map_h + 80, 170])
    map_grid = rows_grid[0].subgridspec(1, 2, width_ratios=[map_w, 900 - map_w])
    ax, key = fig.add_subplot(map_grid[0, 0]), fig.add_subplot(map_grid[0, 1])
    draw_map(ax, world, float(np.median(pos[:, 2])), px_per_m, ((lo[0], lo[1]), (hi[0], hi[1])))
    draw_path(ax, pos[:, :2], pos[-1, :2] if collided[-1] else None)
    ax.plot(*pos[picks - rows[0], :2].T, "o", mfc="white", mec="black", ms=7, label="camera frames below")
    for r in picks:
        k = int(r - rows[0])
        at = (float(pos[k, 0]), float(pos[k, 1]))
        ax.annotate(str(k), at, xytext=(5, 5), textcoords="offset points", fontsize=FONT_SIZE - 1)
    ax.set_title(title, fontsize=FONT_SIZE + 2)
    key.axis("off")  # the legend's own column: it never covers the map
    key.legend(*ax.get_legend_handles_labels(), loc="upper left", fontsize=FONT_SIZE - 1, frameon=False)
    frames_grid = rows_grid[1].subgridspec(1, len(picks))
    axes = [fig.add_subplot(frames_grid[0, c]) for c in range(len(picks))]
    image = None
    for frame_ax, r in zip(axes, picks, strict=True):
        image = show_depth(frame_ax, shard.depth_m(int(r), int(r) + 1)[0], store.meta.max_depth_m)
        frame_ax.set_title(f"camera at step {int(r - rows[0])}", fontsize=FONT_SIZE)
    assert image is not None
    add_depth_colorbar(fig, image, axes)
    description = (
        f"top-down map of {store.path} episodes/{sid} episode {episode} (metres) and {len(picks)} camera frames"
    )
    return save_figure(out, fig, title=title, description=description)


def draw_map(
    ax: Axes,
    world: World,
    height_m: float,
    px_per_m: int,
    bounds: tuple[tuple[float, float], tuple[float, float]],
) -> None:
    """The world's cross-section at `height_m` on `ax`, axes in metres (x right, y up), equal scale."""
    img, _ = top_down(world, height_m, px_per_m, bounds=bounds)
    (x0, _y0), (_x1, y1) = bounds
    h, w = img.shape[:2]
    ax.imshow(img, extent=(x0, x0 + w / px_per_m, y1 - h / px_per_m, y1), origin="upper", interpolation="nearest")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]", fontsize=FONT_SIZE)
    ax.set_ylabel("y [m]", fontsize=FONT_SIZE)
    ax.tick_params(labelsize=FONT_SIZE - 1)
    for name, rgb in MAP_COLOURS.items():  # empty shapes: legend entries only
        ax.fill([], [], color=np.asarray(rgb) / 255, label=f"{name} at {height_m:.1f} m")


def draw_path(ax: Axes, xy: np.ndarray, crash: Sequence[float] | np.ndarray | None) -> None:
    """The flown path from its start, and the collision point if there was one."""
    ax.plot(xy[:, 0], xy[:, 1], color=np.asarray(PATH_COLOUR) / 255, linewidth=2, label="path")
    ax.plot(xy[0, 0], xy[0, 1], "o", color="#00a000", ms=8, label="start", zorder=4)
    if crash is not None:
        ax.plot(crash[0], crash[1], "X", color="#dc0000", ms=12, mec="white", label="collision", zorder=5)


def save_flight_picture(
    out: str | Path,
    world: World,
    trajectory: np.ndarray,
    collision_point: Sequence[float] | None,
    *,
    title: str,
    height_m: float,
    section_length_m: float,
) -> Path:
    """A closed-loop flight from above: the course (axes in metres, section borders dashed), the path, the crash."""
    lo_y, hi_y = min(-10.0, float(trajectory[:, 1].min()) - 5), max(10.0, float(trajectory[:, 1].max()) + 5)
    x1 = float(world.bounds[1][0])
    px_per_m = 6
    width = 1500
    map_w = width - 90  # a long course: the legend goes under the map, which takes the full width
    height = int(np.clip(map_w * (hi_y - lo_y) / x1, 120, 700)) + 150
    fig = new_figure(width, height)
    ax = fig.subplots()
    draw_map(ax, world, height_m, px_per_m, ((0.0, lo_y), (x1, hi_y)))
    draw_path(ax, trajectory[:, :2], None if collision_point is None else collision_point[:2])
    borders = np.arange(section_length_m, x1 - 1e-6, section_length_m)
    for k, x in enumerate(borders):
        ax.axvline(x, color="#888888", linestyle="--", linewidth=1, label="section border" if k == 0 else None)
    ax.set_title(title, fontsize=FONT_SIZE + 2)
    fig.legend(loc="outside lower center", ncols=7, fontsize=FONT_SIZE - 1, frameon=False)
    description = f"top-down map of the course (metres), sections of {section_length_m:g} m, flown path"
    return save_figure(out, fig, title=title, description=description)
