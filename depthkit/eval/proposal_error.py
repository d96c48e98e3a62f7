"""How badly the current seVAE reconstructs the proposed thin structures of unlabelled frames.

A frame whose proposals the model already reconstructs well teaches it little when labelled;
one where it smears them into the background is where a person's labels pay most. This is the
reconstruction term of `depthkit label suggest --model`: per unlabelled frame with proposals,
the mean squared error (depth in [0, 1], at the model's size, valid pixels only) on the pixels
that the proposals cover, as `depthkit eval recon` measures thin pixels.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from depthkit.data.dataset import StoreDataset
from depthkit.label.weights import WeightConfig, is_proposal
from depthkit.models.input import batch_to_input
from depthkit.models.load import load_model
from depthkit.store import open_store

__all__ = ["proposal_errors"]


def proposal_errors(
    store: str | Path,
    checkpoint: str | Path,
    shard_ids: list[str] | None = None,
    *,
    batch: int = 16,
    on_batch: Callable[[int, int], None] | None = None,
    storage_options: Mapping[str, Any] | None = None,
) -> dict[tuple[str, int], float]:
    """(shard, frame) -> the checkpoint's MSE on the proposal pixels of every unlabelled frame
    with proposals (frames whose proposals vanish at the model's size are left out).
    `on_batch(done, total)` is called after each batch (frames)."""
    s = open_store(store, storage_options=dict(storage_options or {}))
    ids = shard_ids or s.shard_ids()
    model = load_model(Path(checkpoint))[0].eval()
    # p_min = 0: every proposal pixel gets nu > 1; on frames without ground truth nothing else does
    ds = StoreDataset(
        store,
        None,
        weights=WeightConfig(p_min=0),
        include_proposals=True,
        shard_ids=ids,
        storage_options=dict(storage_options or {}),
    )
    wanted: list[int] = []
    for k, sid in enumerate(ds.shard_ids):
        obj = s.shard(sid).objects()
        proposal = is_proposal(np.asarray(obj["label"]))
        frame = np.asarray(obj["frame"], np.int64)
        frames = np.setdiff1d(frame[proposal], frame[~proposal])
        wanted += np.flatnonzero((ds.refs[:, 0] == k) & np.isin(ds.refs[:, 1], frames)).tolist()
    errors: dict[tuple[str, int], float] = {}
    for lo in range(0, len(wanted), batch):
        b = ds.gather(wanted[lo : lo + batch])
        x, valid, weight = batch_to_input(b, model.size, torch.device("cpu"))
        mask = (weight > 1) & valid
        with torch.no_grad():
            err = (x - model.reconstruct(x)).pow(2)
        for j, (k, f) in enumerate(b["index"].tolist()):
            n = int(mask[j].sum())
            if n:
                errors[(ds.shard_ids[k], int(f))] = float(err[j][mask[j]].sum()) / n
        if on_batch is not None:
            on_batch(min(lo + batch, len(wanted)), len(wanted))
    return errors
