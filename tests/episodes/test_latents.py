"""Episode latents for the CPN: written by the frame shards' latent writer, tagged by checkpoint."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr

from depthkit.models.checkpoint import save_checkpoint
from depthkit.models.input import depth_to_input
from depthkit.models.latents import (
    EPISODE_LATENT_ARRAYS,
    FLIPPED_LATENT_ARRAY,
    LATENT_ARRAY,
    ensure_episode_latents,
    latents_current,
)
from depthkit.models.load import load_model
from depthkit.models.sevae import SeVAE, SeVAEModelConfig
from depthkit.store import create_store
from depthkit.store import format as fmt
from tests.episodes.helpers import write_episodes


@pytest.fixture(autouse=True)
def quiet(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DEPTHKIT_QUIET", "1")


def _encoder(path: Path, seed: int = 0) -> Path:
    torch.manual_seed(seed)
    state = {"model_config": SeVAEModelConfig(size="135x240").to_dict(), "model": SeVAE(135, 240).state_dict()}
    return save_checkpoint(path, state)


def test_both_latents_match_the_encoder_and_are_kept_until_it_changes(tmp_path: Path) -> None:
    store = create_store(tmp_path / "ep.zarr", height=135, width=240)
    write_episodes(store, 0, [3, 4], horizon=5, rng=np.random.default_rng(0))
    checkpoint = _encoder(tmp_path / "enc.pt")
    sha = ensure_episode_latents(store, checkpoint, batch=3)
    (sid,) = store.shard_ids(fmt.EPISODES)
    shard = store.shard(sid, fmt.EPISODES)
    raw = shard.read(["depth", "valid"])
    model, _ = load_model(checkpoint)
    meta = store.meta
    for name, flip in ((LATENT_ARRAY, False), (FLIPPED_LATENT_ARRAY, True)):
        x = depth_to_input(
            raw["depth"], raw["valid"], depth_unit_m=meta.depth_unit_m, max_depth_m=meta.max_depth_m, flip=flip
        )
        with torch.no_grad():
            want = model.encode(x).numpy()
        np.testing.assert_allclose(np.asarray(shard.array(name)[:]), want, atol=1e-5)
        tags = dict(shard.array(name).attrs)["depthkit"]
        assert tags["checkpoint_sha256"] == sha and tags["flipped"] is flip and tags["size"] == "135x240"
        assert tags["precision"] == "fp32"  # what a flight encodes at for a CPN trained on them
    assert store.stale_staging() == []

    folder = store.local_path / fmt.EPISODES / sid
    before = os.stat(folder).st_ino
    assert ensure_episode_latents(store, checkpoint) == sha  # same encoder: nothing rewritten
    assert os.stat(folder).st_ino == before
    other = _encoder(tmp_path / "other.pt", seed=1)
    assert ensure_episode_latents(store, other) != sha  # another encoder: recomputed
    assert os.stat(folder).st_ino != before


def test_latents_tagged_the_old_way_are_recognised(tmp_path: Path) -> None:
    store = create_store(tmp_path / "ep.zarr", height=135, width=240)
    write_episodes(store, 0, [2], horizon=5, rng=np.random.default_rng(1))
    sha = ensure_episode_latents(store, _encoder(tmp_path / "enc.pt"))
    (sid,) = store.shard_ids(fmt.EPISODES)
    for name in EPISODE_LATENT_ARRAYS:
        arr = zarr.open_array(str(store.local_path / fmt.EPISODES / sid / name), mode="r+")
        arr.attrs.put({"encoder_sha256": sha})
    shard = store.shard(sid, fmt.EPISODES)
    assert latents_current(shard, EPISODE_LATENT_ARRAYS, sha)
    assert not latents_current(shard, EPISODE_LATENT_ARRAYS, "0" * 64)
