"""The seVAE latents μ of episode frames and of their mirrored images (for d').

Computed once with the frozen encoder and kept in each episode shard as ``latent_mu`` and
``latent_mu_flipped`` (n, J), tagged with the encoder checkpoint's sha256; a different
encoder recomputes them. Each array is written under a temporary name and renamed into
place, so a shard never holds half-written latents.
"""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path

import numpy as np
import torch
import zarr

from depthkit.data.normalize import normalize_depth
from depthkit.episodes.errors import EpisodeError
from depthkit.ingest.common import file_sha256
from depthkit.progress import make_progress
from depthkit.store import format as fmt
from depthkit.store.store import Shard, Store

__all__ = ["LATENT_ARRAYS", "encode_frames", "ensure_episode_latents"]

LATENT_ARRAYS = ("latent_mu", "latent_mu_flipped")


def encode_frames(model: torch.nn.Module, shard: Shard, start: int, stop: int, size: tuple[int, int],
                  flip: bool = False) -> np.ndarray:
    """μ (stop - start, J) of frames [start, stop) of a shard, optionally mirrored left-right."""
    from depthkit.train.data import resize_batch

    raw = shard.read(["depth", "valid"], start, stop)
    meta = shard.store.meta
    depth = torch.from_numpy(normalize_depth(raw["depth"], raw["valid"], meta.depth_unit_m, meta.max_depth_m))[:, None]
    valid = torch.from_numpy(raw["valid"])[:, None]
    if flip:
        depth, valid = torch.flip(depth, dims=(-1,)), torch.flip(valid, dims=(-1,))
    depth, _, _ = resize_batch(depth, valid, torch.ones_like(depth), size)
    with torch.no_grad():
        return model.encode(depth).numpy()  # type: ignore[operator]


def _write_array(shard_path: Path, name: str, values: np.ndarray, sha: str) -> None:
    tmp_name = f".{name}.{uuid.uuid4().hex[:10]}"
    arr = zarr.create_array(str(shard_path / tmp_name), shape=values.shape, dtype="float32",
                            chunks=(min(len(values), 4096), values.shape[1]), attributes={"encoder_sha256": sha})
    arr[...] = values
    target = shard_path / name
    old = shard_path / f".{name}.old.{uuid.uuid4().hex[:10]}"
    if target.exists():
        os.rename(target, old)
    os.rename(shard_path / tmp_name, target)
    shutil.rmtree(old, ignore_errors=True)


def ensure_episode_latents(store: Store, checkpoint: str | Path, batch: int = 64) -> str:
    """Make sure every episode shard has latents from `checkpoint`; returns its sha256."""
    from depthkit.train.sevae import load_model

    store.require_writable()
    ids = store.shard_ids(fmt.EPISODES)
    if not ids:
        raise EpisodeError(f"{store.path}: no episodes to encode")
    sha = file_sha256(checkpoint)
    todo = []
    for sid in ids:
        shard = store.shard(sid, fmt.EPISODES)
        if not all(shard.has(n) and shard.array(n).attrs.get("encoder_sha256") == sha for n in LATENT_ARRAYS):
            todo.append(shard)
    if not todo:
        return sha
    model, cfg = load_model(checkpoint)
    size = model.size
    with make_progress() as progress:
        task = progress.add_task("encode episode frames", total=2 * sum(s.n_frames for s in todo), rate="")
        for shard in todo:
            for name, flip in zip(LATENT_ARRAYS, (False, True), strict=True):
                parts = []
                for start in range(0, shard.n_frames, batch):
                    stop = min(start + batch, shard.n_frames)
                    parts.append(encode_frames(model, shard, start, stop, size, flip))
                    progress.advance(task, stop - start)
                _write_array(store.local_path / fmt.EPISODES / shard.id, name, np.concatenate(parts), sha)
    return sha
