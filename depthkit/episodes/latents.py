"""The seVAE latents μ of episode frames and of their mirrored images (for d').

Computed once with the frozen encoder and kept in each episode shard as ``latent_mu`` (the name
``depthkit encode`` uses for frame shards) and ``latent_mu_flipped`` (n, J), tagged with the
encoder checkpoint's sha256; a different encoder recomputes them. The shard is rebuilt in
``.staging/`` and swapped in atomically, so it never holds half-written latents.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import zarr

from depthkit.data.normalize import normalize_depth
from depthkit.episodes.errors import EpisodeError
from depthkit.ingest.common import file_sha256
from depthkit.progress import make_progress
from depthkit.store import format as fmt
from depthkit.store.rewrite import stage_copy, staging_dir
from depthkit.store.store import Shard, Store
from depthkit.store.writer import publish

__all__ = ["LATENT_ARRAYS", "encode_frames", "ensure_episode_latents"]

LATENT_ARRAYS = ("latent_mu", "latent_mu_flipped")


def encode_frames(
    model: torch.nn.Module, shard: Shard, start: int, stop: int, size: tuple[int, int], flip: bool = False
) -> np.ndarray:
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


def _publish_latents(store: Store, shard_id: str, values: dict[str, np.ndarray], sha: str) -> None:
    """Rebuild the episode shard with new latent arrays and swap it in atomically."""
    staging = staging_dir(store, shard_id, "latents")
    stage_copy(store.local_path / fmt.EPISODES / shard_id, staging, set(LATENT_ARRAYS))
    for name, arr in values.items():
        z = zarr.create_array(
            str(staging / name),
            shape=arr.shape,
            dtype="float32",
            chunks=(min(len(arr), 4096), arr.shape[1]),
            attributes={"encoder_sha256": sha},
        )
        z[...] = arr
    publish(store, staging, shard_id, replace=True, root=fmt.EPISODES)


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
    model, _ = load_model(checkpoint)
    size = model.size
    with make_progress() as progress:
        task = progress.add_task("encode episode frames", total=2 * sum(s.n_frames for s in todo), rate="")
        for shard in todo:
            values = {}
            for name, flip in zip(LATENT_ARRAYS, (False, True), strict=True):
                parts = []
                for start in range(0, shard.n_frames, batch):
                    stop = min(start + batch, shard.n_frames)
                    parts.append(encode_frames(model, shard, start, stop, size, flip))
                    progress.advance(task, stop - start)
                values[name] = np.concatenate(parts)
            _publish_latents(store, shard.id, values, sha)
    return sha
