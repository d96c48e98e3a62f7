from __future__ import annotations

import h5py
import numpy as np
import torch

from depthkit.data import ExportDataset, StoreDataset, export_split, make_loader, make_split, open_export
from depthkit.data.normalize import INVALID_VALUE
from depthkit.label.weights import thin_weights
from depthkit.store import open_store


def test_items_shapes_dtypes_normalisation_and_weights(split_store) -> None:
    make_split(split_store, val=0.2)
    ds = StoreDataset(split_store.path, "default", "train", with_instances=True)
    item = ds[0]
    assert item["depth"].shape == (1, 36, 48) and item["depth"].dtype == torch.float32
    assert item["valid"].dtype == torch.bool and item["weight"].dtype == torch.float32
    shard_i, frame = item["index"].tolist()
    shard = open_store(split_store.path).shard(ds.shard_ids[shard_i])
    raw = shard.read(["depth", "valid", "instances"], frame, frame + 1)
    expect = raw["depth"][0] * 0.001 / 10.0
    np.testing.assert_allclose(item["depth"][0].numpy()[raw["valid"][0]], expect[raw["valid"][0]], atol=1e-6)
    assert item["depth"][0, 0, 0] == INVALID_VALUE and not item["valid"][0, 0, 0]
    assert float(item["depth"].max()) <= 1.0
    thin = [1] if (shard.objects()["thin"]).any() else []
    np.testing.assert_array_equal(item["weight"][0].numpy(), thin_weights(raw["instances"][0], thin))


def test_flip_moves_everything_together(split_store) -> None:
    make_split(split_store, val=0.2)
    plain = StoreDataset(split_store.path, "default", "train", with_instances=True)
    flipping = StoreDataset(split_store.path, "default", "train", with_instances=True, flip=True)
    torch.manual_seed(0)
    seen_flip = False
    for i in range(12):
        a, b = plain[i], flipping[i]
        if bool(b["flipped"]):
            seen_flip = True
            for key in ("depth", "valid", "weight", "instances"):
                assert torch.equal(torch.flip(a[key], dims=(-1,)), b[key])
        else:
            assert torch.equal(a["depth"], b["depth"])
    assert seen_flip


def test_two_workers_give_each_frame_once_per_epoch(split_store) -> None:
    make_split(split_store, val=0.2)
    ds = StoreDataset(split_store.path, "default", "train")
    loader = make_loader(ds, batch_size=16, workers=2, seed=1)
    seen = [tuple(ix) for batch in loader for ix in batch["index"].tolist()]
    assert len(seen) == len(ds) and len(set(seen)) == len(ds)
    loader.sampler.set_epoch(1)  # type: ignore[attr-defined]
    again = [tuple(ix) for batch in loader for ix in batch["index"].tolist()]
    assert sorted(again) == sorted(seen) and again != seen


def test_distributed_sampler_partitions_frames(split_store) -> None:
    from depthkit.data import DistributedShardAwareSampler

    make_split(split_store, val=0.2)
    ds = StoreDataset(split_store.path, "default", "train")
    parts = [list(DistributedShardAwareSampler(ds, num_replicas=3, rank=r, seed=2)) for r in range(3)]
    assert len({len(p) for p in parts}) == 1
    assert set().union(*map(set, parts)) == set(range(len(ds)))


def test_export_round_trip_hdf5_and_zarr(split_store, tmp_path) -> None:
    make_split(split_store, val=0.2)
    ds = StoreDataset(split_store.path, "default", "val", with_instances=True)
    for fmt in ("hdf5", "zarr"):
        out = export_split(split_store, tmp_path / f"val.{fmt}", side="val", format=fmt)
        assert not list(tmp_path.glob(".val*partial*"))
        ex = ExportDataset(out)
        assert len(ex) == len(ds)
        for i in (0, len(ds) - 1):
            a = ds[i]
            b = ex[i]
            assert torch.equal(a["index"], b["index"])
            for key in ("depth", "valid", "weight", "instances"):
                assert torch.allclose(a[key].float(), b[key].float()), key
        with open_export(out) as e:
            assert e.attrs["side"] == "val" and e.attrs["weighting"]["w_const"] == 6000
    with h5py.File(tmp_path / "val.hdf5") as f:  # plain h5py reads it
        assert f["depth"].dtype == np.uint16 and f["depth"].chunks == (1, 36, 48)
        assert f["weight"].shape[0] == len(ds)


def test_proposals_change_the_weights_only_on_frames_without_labels(tmp_path) -> None:
    """What `train sevae --proposals` trains on: frame 0 is hand-labelled, 1 and 2 carry proposals."""
    from depthkit.label import propose
    from tests.label.test_auto import real_store

    store, _ = real_store(tmp_path / "s.zarr")
    propose(store)
    plain = StoreDataset(tmp_path / "s.zarr", split=None)
    with_props = StoreDataset(tmp_path / "s.zarr", split=None, include_proposals=True)
    for i in range(3):
        a, b = plain[i]["weight"], with_props[i]["weight"]
        if i == 0:
            assert torch.equal(a, b) and (a > 1).any()
        else:
            assert (a == 1).all() and (b > 1).any()
