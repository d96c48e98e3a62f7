"""Contact sheets of a store: depth, valid mask, instances (thin ones highlighted) and loss weights per frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from depthkit import figures, viz
from depthkit.errors import InputError
from depthkit.label.weights import WeightConfig, thin_weights
from depthkit.store.store import Store

__all__ = ["frame_tiles", "preview", "weight_tile"]


def weight_tile(
    depth_m: np.ndarray,
    valid: np.ndarray,
    instances: np.ndarray,
    thin_ids: list[int],
    max_depth_m: float,
    config: WeightConfig | None = None,
) -> tuple[np.ndarray, float]:
    """The seVAE weights ν as a heat map over grey depth, thin instances outlined; (RGB, max ν)."""
    cfg = config or WeightConfig()
    nu = thin_weights(instances, thin_ids, w_const=cfg.w_const, nu_min=cfg.nu_min, p_min=cfg.p_min)
    grey = np.repeat((np.clip(1.0 - depth_m / max_depth_m, 0, 1) * 160 * valid)[..., None], 3, axis=2)
    top = float(nu.max(initial=1.0))
    heat = viz.colorize_heat(nu, vmax=top).astype(np.float32)
    heavy = (nu != 1)[..., None]
    rgb = np.where(heavy, heat, grey).astype(np.uint8)  # weight 1: plain grey depth
    thin = np.isin(instances, np.asarray(thin_ids, dtype=instances.dtype)) & (instances > 0)
    if thin.any():
        viz.outline(rgb, thin, (0, 255, 255))
    return np.ascontiguousarray(rgb), top


def frame_tiles(store: Store, shard_id: str, frame: int, tile_height: int) -> list[np.ndarray]:
    """The tiles of one frame: depth, valid mask, instances, loss weights."""
    shard = store.shard(shard_id)
    arrays = shard.read(["depth", "valid", "instances"], frame, frame + 1)
    depth = arrays["depth"][0].astype(np.float32) * store.meta.depth_unit_m
    valid = arrays["valid"][0]
    inst = arrays["instances"][0]
    obj = shard.objects()
    sel = (obj["frame"] == frame) & obj["thin"].astype(bool)
    thin_ids = [int(i) for i in obj["instance"][sel]]
    tiles = [
        viz.label_tile(
            viz.resize(viz.colorize_depth(depth, store.meta.max_depth_m, valid), tile_height),
            f"{shard_id}[{frame}] depth",
        ),
        viz.label_tile(viz.resize(viz.colorize_mask(valid), tile_height), "valid"),
        viz.label_tile(
            viz.resize(viz.colorize_instances(inst, thin_ids), tile_height), f"instances ({len(thin_ids)} thin)"
        ),
    ]
    heat, top = weight_tile(depth, valid, inst, thin_ids, store.meta.max_depth_m)
    tiles.append(viz.label_tile(viz.resize(heat, tile_height), f"weights ν (max {top:.0f})"))
    return tiles


def preview(store: Store, out: str | Path, *, n: int = 16, shard_id: str | None = None, tile_height: int = 135) -> Path:
    """Write a PNG contact sheet of `n` frames spread evenly over the store (or one shard)."""
    if n < 1:
        raise InputError(f"--n must be at least 1, got {n}")
    ids = [shard_id] if shard_id else store.shard_ids()
    frames = [(sid, i) for sid in ids for i in range(store.shard(sid).n_frames)]
    if not frames:
        raise InputError(f"{store.path}: no frames to preview")
    picks = np.unique(np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int))
    tiles: list[np.ndarray] = []
    for p in picks:
        sid, i = frames[p]
        tiles.append(np.concatenate(frame_tiles(store, sid, i, tile_height), axis=1))
    sheet = viz.grid(tiles, columns=2 if len(tiles) > 4 else 1)
    width = sheet.shape[1]
    bars = [
        figures.depth_scale_bar(width, store.meta.max_depth_m),
        figures.scale_bar(width, _weight_colours(), 0.0, 1.0, "weights ν (share of the tile's max ν)"),
    ]
    return figures.save_image(
        out,
        np.concatenate([sheet, *bars], axis=0),
        title=f"depthkit preview of {store.path}",
        description=(
            f"{len(tiles)} frames, each: depth, valid mask, instances (thin ones yellow, outlined red), "
            "seVAE loss weights ν over grey depth (thin obstacles outlined cyan)"
        ),
    )


def _weight_colours() -> np.ndarray:
    """The 256 colours of `viz.colorize_heat`, low to high."""
    return viz.colorize_heat(np.linspace(0.0, 1.0, 256)[None], vmax=1.0)[0]
