"""The seVAE latent means μ of stored frames, kept in their shards: one writer for both kinds.

Frame shards (``depthkit encode``) get ``latent_mu``; episode shards (for the CPN's d') get
``latent_mu`` and ``latent_mu_flipped``, μ of the mirrored frames. Each is an (n_frames, J)
float32 array whose ``depthkit`` attribute names the encoder checkpoint (path, SHA-256),
the model kind, its input size and J. Frames become model input by `depth_to_input`, as
in training. A shard is rebuilt with the new arrays by `rewrite_shard` (locally in the
store's ``.staging/`` folder, files hard-linked, and swapped in by the atomic publish; on an
object store in the shard's rewrite lease): readers see it with all its latents or without
them.

`encode_store` encodes shard after shard here; `EncodeTask` and `encode_one` make one frame
shard a Dask task (`depthkit.cluster`) that loads the model and publishes where it runs.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from depthkit.episodes.errors import EpisodeError
from depthkit.errors import InputError, StoreError
from depthkit.models.input import depth_to_input
from depthkit.models.load import load_model
from depthkit.models.precision import autocast, channels_last, resolve_precision, to_layout
from depthkit.models.sevae import SeVAE, SeVAEModelConfig
from depthkit.progress import make_progress
from depthkit.store import format as fmt
from depthkit.store import open_store
from depthkit.store.ids import file_sha256
from depthkit.store.shard import Shard
from depthkit.store.staging import rewrite_shard
from depthkit.store.store import Store

__all__ = [
    "EPISODE_LATENT_ARRAYS",
    "FLIPPED_LATENT_ARRAY",
    "LATENT_ARRAY",
    "EncodeTask",
    "encode_frames",
    "encode_one",
    "encode_store",
    "encode_tasks",
    "encoder_tags",
    "ensure_episode_latents",
    "latents_current",
    "latents_precision",
    "read_latents",
    "write_latents",
]

LATENT_ARRAY = fmt.LATENT_MU
FLIPPED_LATENT_ARRAY = fmt.LATENT_MU_FLIPPED
EPISODE_LATENT_ARRAYS = (LATENT_ARRAY, FLIPPED_LATENT_ARRAY)
CHUNK_FRAMES = 4096  # frames per zarr chunk of a latent array (2 MiB at J = 128)


def encoder_tags(
    checkpoint: str | Path, model: SeVAE, config: SeVAEModelConfig, precision: str = "fp32"
) -> dict[str, Any]:
    """The ``depthkit`` attribute of latents computed with `model` from `checkpoint` at the
    resolved `precision` (``fp32`` or ``bf16``): a flight encodes as its CPN's latents were."""
    size = model.size
    return {
        "checkpoint": str(Path(checkpoint).resolve()),
        "checkpoint_sha256": file_sha256(checkpoint),
        "model": config.kind,
        "size": f"{size[0]}x{size[1]}",
        "latent_dim": model.latent_dim,
        "precision": precision,
    }


def latents_precision(store: Store, root: str = fmt.EPISODES, name: str = LATENT_ARRAY) -> str:
    """The precision the latents under `root` were encoded with (their attribute; ``fp32``,
    what depthkit always used, where it is absent)."""
    for sid in store.shard_ids(root):
        shard = store.shard(sid, root)
        if shard.has(name):
            tags = dict(shard.array(name).attrs).get("depthkit")
            found = tags.get("precision") if isinstance(tags, dict) else None
            return found if found in ("fp32", "bf16") else "fp32"
    return "fp32"


def latents_current(shard: Shard, names: Sequence[str], sha256: str) -> bool:
    """Whether `shard` holds every array of `names`, computed by the checkpoint with `sha256`.

    Episode latents written before the ``depthkit`` attribute carried ``encoder_sha256``."""
    for name in names:
        if not shard.has(name):
            return False
        attrs = dict(shard.array(name).attrs)
        tags = attrs.get("depthkit")
        found = tags.get("checkpoint_sha256") if isinstance(tags, dict) else attrs.get("encoder_sha256")
        if found != sha256:
            return False
    return True


def encode_frames(
    model: SeVAE,
    shard: Shard,
    start: int,
    stop: int,
    *,
    flip: bool = False,
    device: str | torch.device = "cpu",
    precision: str = "fp32",
) -> np.ndarray:
    """μ (stop - start, J) float32 of frames [start, stop) of a shard, optionally mirrored left-right."""
    names = ["depth", "valid"] if shard.has("valid") else ["depth"]
    raw = shard.read(names, start, stop)
    meta = shard.store.meta
    x = depth_to_input(
        raw["depth"],
        raw.get("valid"),
        depth_unit_m=meta.depth_unit_m,
        max_depth_m=meta.max_depth_m,
        size=model.size,
        flip=flip,
    )
    with torch.no_grad(), autocast(precision, device):
        return model.encode(to_layout(x.to(device))).float().cpu().numpy()


def write_latents(
    store: Store, shard_id: str, values: dict[str, np.ndarray], tags: dict[str, Any], *, root: str = fmt.SHARDS
) -> None:
    """Rebuild shard `shard_id` of `root` with the (n_frames, J) arrays `values`, swapped in atomically."""
    with rewrite_shard(store, shard_id, set(values), "latents", root=root) as rewrite:
        for name, arr in values.items():
            z = rewrite.group.create_array(
                name,
                shape=arr.shape,
                chunks=(max(1, min(len(arr), CHUNK_FRAMES)), arr.shape[1]),
                dtype="float32",
                dimension_names=("frame", "latent"),
                attributes={"depthkit": {**tags, "flipped": name == FLIPPED_LATENT_ARRAY}},
            )
            z[...] = arr


def _encode_shards(
    store: Store,
    shards: Sequence[Shard],
    names: Sequence[str],
    checkpoint: str | Path,
    *,
    root: str,
    batch: int,
    device: str | torch.device,
    precision: str,
    advance: Callable[[int], None] = lambda _n: None,
) -> Iterator[tuple[str, int]]:
    """Encode and publish each of `shards`; yields (shard id, frames) as each is published."""
    model, config = load_model(checkpoint, device)
    channels_last(model)
    tags = encoder_tags(checkpoint, model, config, precision)
    for shard in shards:
        values = {}
        for name in names:
            mus = np.zeros((shard.n_frames, model.latent_dim), np.float32)
            for start in range(0, shard.n_frames, batch):
                stop = min(start + batch, shard.n_frames)
                flip = name == FLIPPED_LATENT_ARRAY
                mus[start:stop] = encode_frames(
                    model, shard, start, stop, flip=flip, device=device, precision=precision
                )
                advance(stop - start)
            values[name] = mus
        write_latents(store, shard.id, values, tags, root=root)
        yield shard.id, shard.n_frames


def encode_store(
    store: str | Path,
    checkpoint: str | Path,
    *,
    batch: int = 64,
    device: str | torch.device = "cpu",
    precision: str = "auto",
    storage_options: dict[str, Any] | None = None,
    advance: Callable[[int], None] = lambda _n: None,
) -> Iterator[tuple[str, int]]:
    """Encode every committed frame shard; yields (shard id, frames) as each shard is published.

    With bf16 (`depthkit.models.precision`) the latents are computed under autocast and
    stored as float32, as always. `advance` is called with the frames of each batch encoded."""
    if batch < 1:
        raise InputError(f"--batch must be at least 1, got {batch}")
    precision = resolve_precision(precision, device)
    st = open_store(store, "a", storage_options)
    shards = [st.shard(sid) for sid in st.shard_ids()]
    yield from _encode_shards(
        st,
        shards,
        [LATENT_ARRAY],
        checkpoint,
        root=fmt.SHARDS,
        batch=batch,
        device=device,
        precision=precision,
        advance=advance,
    )


@dataclass(frozen=True)
class EncodeTask:
    """One frame shard to encode with `checkpoint` wherever it runs (the checkpoint's path is
    one the workers can read)."""

    store: str
    shard_id: str
    checkpoint: str
    batch: int = 64
    device: str = "cpu"
    precision: str = "fp32"
    storage_options: dict[str, Any] | None = field(default=None, compare=False)


def _writable_store(store: str | Path, storage_options: dict[str, Any] | None) -> Store:
    return open_store(store, "a", storage_options)  # any store: `rewrite_shard` commits without rename too


def encode_tasks(
    store: str | Path,
    checkpoint: str | Path,
    *,
    batch: int = 64,
    device: str = "cpu",
    precision: str = "auto",
    storage_options: dict[str, Any] | None = None,
) -> list[EncodeTask]:
    """One checked task per committed frame shard of `store`, as `encode_store` would encode them."""
    if batch < 1:
        raise InputError(f"--batch must be at least 1, got {batch}")
    if not Path(checkpoint).is_file():
        raise InputError(f"{checkpoint}: no such checkpoint")
    precision = resolve_precision(precision, device)
    st = _writable_store(store, storage_options)
    ckpt = str(Path(checkpoint).resolve())
    return [EncodeTask(st.path, sid, ckpt, batch, device, precision, storage_options) for sid in st.shard_ids()]


def encode_one(task: EncodeTask) -> dict[str, Any]:
    """One shard as a task: the model loaded here, its latents published; shard id and frames."""
    st = _writable_store(task.store, task.storage_options)
    shard = st.shard(task.shard_id)
    done = dict(
        _encode_shards(
            st,
            [shard],
            [LATENT_ARRAY],
            task.checkpoint,
            root=fmt.SHARDS,
            batch=task.batch,
            device=task.device,
            precision=task.precision,
        )
    )
    return {"shard": task.shard_id, "frames": done[task.shard_id]}


def ensure_episode_latents(store: Store, checkpoint: str | Path, batch: int = 64) -> str:
    """Make sure every episode shard has both latent arrays from `checkpoint`; returns its sha256."""
    store.require_writable()
    ids = store.shard_ids(fmt.EPISODES)
    if not ids:
        raise EpisodeError(f"{store.path}: no episodes to encode")
    sha = file_sha256(checkpoint)
    shards = [store.shard(sid, fmt.EPISODES) for sid in ids]
    todo = [s for s in shards if not latents_current(s, EPISODE_LATENT_ARRAYS, sha)]
    if not todo:
        return sha
    with make_progress() as progress:
        total = len(EPISODE_LATENT_ARRAYS) * sum(s.n_frames for s in todo)
        task = progress.add_task("encode episode frames", total=total, rate="")
        for _ in _encode_shards(
            store,
            todo,
            EPISODE_LATENT_ARRAYS,
            checkpoint,
            root=fmt.EPISODES,
            batch=batch,
            device="cpu",
            precision="fp32",
            advance=lambda n: progress.advance(task, n),
        ):
            pass
    return sha


def read_latents(store: str | Path, shard_id: str, *, root: str = fmt.SHARDS, name: str = LATENT_ARRAY) -> np.ndarray:
    """The (n_frames, J) latents `encode_store` (or `ensure_episode_latents`) wrote for one shard."""
    shard = open_store(store).shard(shard_id, root)
    if not shard.has(name):
        raise StoreError(f"{store}/{root}/{shard_id}: no latents; run 'depthkit encode'")
    return np.asarray(shard.array(name)[:])
