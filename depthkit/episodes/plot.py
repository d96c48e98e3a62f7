"""Top-down pictures of episodes: obstacles, the trajectory, the collision point, camera frames."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from depthkit import viz
from depthkit.episodes.errors import EpisodeError
from depthkit.sim.world import World
from depthkit.store import format as fmt
from depthkit.store.store import Store

__all__ = ["draw_track", "plot_episode", "top_down"]

PX_PER_M = 8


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
    img[solid] = (70, 70, 80)
    # thin obstacles are thinner than a map pixel: draw them one pixel wide at least
    near_thin = (dist <= 0.75 / px_per_m).reshape(h, w) & np.isin(inst.reshape(h, w), thin_ids)
    img[thin | near_thin] = (240, 120, 0)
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
    img, affine = top_down(world, float(np.median(pos[:, 2])), px_per_m, bounds=((lo[0], lo[1]), (hi[0], hi[1])))
    draw_track(img, affine, pos[:, :2], (30, 90, 220), pos[-1, :2] if collided[-1] else None)
    img = viz.label_tile(
        img, f"{sid} episode {episode}: {len(rows)} steps, {'collision' if collided[-1] else 'timeout'}"
    )
    picks = rows[np.unique(np.linspace(0, len(rows) - 1, min(frames, len(rows))).round().astype(int))]
    tiles = []
    for r in picks:
        d = shard.depth_m(int(r), int(r) + 1)[0]
        tiles.append(viz.label_tile(viz.colorize_depth(d, store.meta.max_depth_m), f"step {int(r - rows[0])}"))
    strip = viz.grid(tiles, columns=min(len(tiles), 2))
    width = max(img.shape[1], 720)
    strip = cv2.resize(
        strip, (width, max(1, round(strip.shape[0] * width / strip.shape[1]))), interpolation=cv2.INTER_AREA
    )
    if img.shape[1] < width:
        pad = np.full((img.shape[0], width - img.shape[1], 3), 255, np.uint8)
        img = np.concatenate([img, pad], axis=1)
    return viz.save_png(out, np.concatenate([img, strip], axis=0))
