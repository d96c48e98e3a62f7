from __future__ import annotations

import numpy as np
import pytest
import torch

from depthkit.data import DataError, StoreDataset, ThreadLoader, make_loader, make_split
from depthkit.label.weights import thin_weights
from depthkit.store import open_store


def reference(ds: StoreDataset) -> dict[tuple[int, int], dict[str, np.ndarray]]:
    """Every frame of `ds` built straight from the store, keyed by its index."""
    store = open_store(ds.path)
    out = {}
    for shard_i, sid in enumerate(ds.shard_ids):
        shard = store.shard(sid)
        raw = shard.read(["depth", "valid", "instances"])
        obj = shard.objects()
        for f in range(shard.n_frames):
            thin = obj["instance"][(obj["frame"] == f) & obj["thin"]]
            out[(shard_i, f)] = {
                "depth": np.minimum(raw["depth"][f] * np.float32(0.001 / 10.0), 1.0).astype(np.float32),
                "valid": raw["valid"][f],
                "weight": thin_weights(raw["instances"][f], thin),
            }
    return out


@pytest.mark.parametrize("backend", ["thread", "process"])
def test_backends_build_every_frame_once_and_right(split_store, backend: str) -> None:
    make_split(split_store, val=0.2)
    ds = StoreDataset(split_store.path, "default", "train", flip=True)
    expect = reference(ds)
    loader = make_loader(ds, batch_size=16, workers=2, seed=3, backend=backend)  # type: ignore[arg-type]
    seen = []
    for batch in loader:
        for row, ix in enumerate(batch["index"].tolist()):
            seen.append(tuple(ix))
            want = expect[tuple(ix)]
            mirrored = bool(batch["flipped"][row])
            for key in ("depth", "valid", "weight"):
                got = batch[key][row, 0].numpy()
                np.testing.assert_array_equal(got[:, ::-1] if mirrored else got, want[key], err_msg=key)
    assert sorted(seen) == sorted(expect) and len(seen) == len(set(seen))


def test_thread_loader_repeats_with_the_seed(split_store) -> None:
    make_split(split_store, val=0.2)
    ds = StoreDataset(split_store.path, "default", "train", flip=True)

    def epoch() -> list[tuple[list[int], list[bool]]]:
        torch.manual_seed(11)
        loader = make_loader(ds, batch_size=8, workers=2, seed=0, backend="thread")
        assert isinstance(loader, ThreadLoader)
        return [(b["index"][:, 1].tolist(), b["flipped"].tolist()) for b in loader]

    first, second = epoch(), epoch()
    assert first == second
    flips = [f for _, fl in first for f in fl]
    assert any(flips) and not all(flips)


def test_frames_without_thin_objects_weigh_one(split_store) -> None:
    ds = StoreDataset(split_store.path, split=None, shard_ids=["seq0"])  # seq0 has no rods
    batch = ds.gather(list(range(len(ds))))
    assert torch.equal(batch["weight"], torch.ones_like(batch["weight"]))
    assert "instances" not in ds._cache[(0, 0)]  # nothing needed the instance maps


def test_bad_backend_and_worker_count(split_store) -> None:
    ds = StoreDataset(split_store.path, split=None)
    with pytest.raises(DataError, match="backend"):
        make_loader(ds, backend="fork")  # type: ignore[arg-type]
    with pytest.raises(DataError, match="at least one"):
        ThreadLoader(ds, iter([]), batch_size=4, workers=0)  # type: ignore[arg-type]
