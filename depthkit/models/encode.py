"""Writing each frame's latent mean into the store, for training the CPN.

Every shard is rebuilt in the store's ``.staging/`` folder with its files hard-linked (copied
where links are impossible; ``zarr.json`` files always copied), a new array
(n_frames, J) float32 ``latent_mu`` is added, and the shard is swapped in by the store's atomic publish:
readers see the shard with all its latents or without them. The array's attributes name the
checkpoint (path and SHA-256), the model kind and its input size. Frames are resized to the
model's input size as in training.
"""

from __future__ import annotations

import hashlib
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch
import zarr

from depthkit.data.dataset import StoreDataset
from depthkit.data.loader import make_loader
from depthkit.errors import InputError, StoreError
from depthkit.models.precision import autocast, channels_last, resolve_precision, to_layout
from depthkit.store import format as fmt
from depthkit.store import open_store
from depthkit.store.rewrite import stage_copy
from depthkit.store.writer import publish
from depthkit.train.data import resize_batch
from depthkit.train.sevae import load_model

__all__ = ["LATENT_ARRAY", "encode_store", "read_latents"]

LATENT_ARRAY = "latent_mu"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def encode_store(
    store: str | Path,
    checkpoint: str | Path,
    *,
    batch: int = 64,
    device: str | torch.device = "cpu",
    precision: str = "auto",
) -> Iterator[tuple[str, int]]:
    """Encode every committed shard; yields (shard id, frames) as each shard is published.

    With bf16 (`depthkit.models.precision`) the latents are computed under autocast and
    stored as float32, as always."""
    if batch < 1:
        raise InputError(f"--batch must be at least 1, got {batch}")
    precision = resolve_precision(precision, device)
    st = open_store(store, "a")
    if not st.is_local:
        raise StoreError(f"{st.path}: encoding needs a local store (atomic rename)")
    model, config = load_model(checkpoint, device)
    channels_last(model)
    size = model.size
    attrs = {
        "checkpoint": str(Path(checkpoint).resolve()),
        "checkpoint_sha256": _sha256(Path(checkpoint)),
        "model": "vanilla-vae" if config.vanilla else "sevae",
        "size": f"{size[0]}x{size[1]}",
        "latent_dim": model.latent_dim,
    }
    root = st.local_path
    for shard_id in st.shard_ids():
        ds = StoreDataset(store, None, shard_ids=[shard_id], flip=False)
        loader = make_loader(ds, batch_size=batch, workers=0, shuffle=False)
        mus = np.zeros((len(ds), model.latent_dim), np.float32)
        with torch.no_grad():
            for b in loader:
                x, _, _ = resize_batch(b["depth"], b["valid"], b["weight"], size)
                with autocast(precision, device):
                    mu = model.encode(to_layout(x.to(device))).float().cpu().numpy()
                mus[b["index"][:, 1].numpy()] = mu
        staging = root / fmt.STAGING / f"{shard_id}.encode.{uuid.uuid4().hex[:12]}"
        staging.parent.mkdir(parents=True, exist_ok=True)
        try:
            stage_copy(root / fmt.SHARDS / shard_id, staging, {LATENT_ARRAY})
            group = zarr.open_group(str(staging), mode="r+")
            arr = group.create_array(
                LATENT_ARRAY,
                shape=mus.shape,
                chunks=(fmt.FRAMES_PER_SHARD, mus.shape[1]),
                dtype="float32",
                dimension_names=("frame", "latent"),
                attributes={"depthkit": attrs},
            )
            arr[:] = mus
            publish(st, staging, shard_id, replace=True)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        yield shard_id, len(mus)


def read_latents(store: str | Path, shard_id: str) -> np.ndarray:
    """The (n_frames, J) latents `encode_store` wrote for one shard."""
    shard = open_store(store).shard(shard_id)
    if not shard.has(LATENT_ARRAY):
        raise StoreError(f"{store}/shards/{shard_id}: no latents; run 'depthkit encode'")
    return np.asarray(shard.array(LATENT_ARRAY)[:])
