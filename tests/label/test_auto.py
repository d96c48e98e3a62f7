from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from depthkit.label import PROPOSED_LABEL, LabelError, label_auto, propose, rewrite_labels, shard_weights
from depthkit.label import rewrite as rewrite_module
from depthkit.samples.frames import synthetic_frames
from depthkit.store import ShardWriter, Source, create_store, open_store
from depthkit.store import staging as staging_module
from tests.conftest import tree_digest
from tests.label.helpers import INTR, SHA, synthetic_store


def unflag(path: Path, shard_id: str = "rec") -> None:
    """Clear every thin flag and width, as an ingester that does not know them would write."""
    store = open_store(path, "a")
    obj = store.shard(shard_id).objects()
    rewrite_labels(
        store, shard_id, objects=obj | {"thin": np.zeros_like(obj["thin"]), "width_m": np.zeros_like(obj["width_m"])}
    )


def test_sim_objects_keep_their_true_width(tmp_path: Path) -> None:
    synthetic_store(tmp_path / "s.zarr", n=3)
    store = open_store(tmp_path / "s.zarr", "a")
    before = store.shard("rec").objects()
    obj = before | {"thin": np.zeros_like(before["thin"])}
    rewrite_labels(store, "rec", objects=obj)
    assert not open_store(tmp_path / "s.zarr").shard("rec").attrs["labeled"]
    report = label_auto(store, max_width_m=0.05)
    after = open_store(tmp_path / "s.zarr").shard("rec").objects()
    np.testing.assert_array_equal(after["width_m"], before["width_m"])
    np.testing.assert_array_equal(after["thin"], (before["width_m"] <= 0.05) & (after["pixels"] > 0))
    assert after["thin"].sum() == report.total("thin") > 0
    assert open_store(tmp_path / "s.zarr").shard("rec").attrs["labeled"]
    narrower = label_auto(store, max_width_m=0.02)
    assert narrower.total("thin") < report.total("thin")


def test_measured_sources_get_widths_and_flags(tmp_path: Path) -> None:
    synthetic_store(tmp_path / "s.zarr", n=3, kind="nyu")
    truth = open_store(tmp_path / "s.zarr").shard("rec").objects()
    unflag(tmp_path / "s.zarr")
    store = open_store(tmp_path / "s.zarr", "a")
    label_auto(store)
    got = open_store(tmp_path / "s.zarr").shard("rec").objects()
    present = got["pixels"] > 0
    np.testing.assert_array_equal(got["thin"][present], truth["width_m"][present] <= 0.05)
    rods = present & truth["thin"]
    assert rods.any() and (got["width_m"][rods] < 0.05).all() and (got["width_m"][rods] > 0.005).all()
    assert (got["width_m"][present & ~truth["thin"]] > 0.3).all()
    before = tree_digest(tmp_path / "s.zarr")
    assert label_auto(store).total("rewritten") == 0  # nothing changed: nothing rewritten
    assert tree_digest(tmp_path / "s.zarr") == before


def test_objects_beyond_range_are_not_thin(tmp_path: Path) -> None:
    store = create_store(tmp_path / "s.zarr", height=40, width=60, max_depth_m=10.0)
    depth = np.full((40, 60), 5.0, np.float32)
    inst = np.zeros((40, 60), np.uint16)
    inst[:, 10:13] = 1
    depth[:, 10:13] = 2.0  # a near rod
    inst[:, 40:43] = 2
    depth[:, 40:43] = 12.0  # a rod beyond the sensor's range
    with ShardWriter(store, "a", source=Source("nyu", "x", SHA), sequence="a", intrinsics=INTR) as w:
        w.append(depth, timestamp_ns=0, instances=inst)
        w.add_object(0, 1, pixels=120, width_m=0.0, thin=False, label="pole")
        w.add_object(0, 2, pixels=120, width_m=0.0, thin=False, label="pole")
        w.commit()
    label_auto(store)
    obj = open_store(tmp_path / "s.zarr").shard("a").objects()
    assert obj["thin"].tolist() == [True, False]
    assert obj["pixels"].tolist() == [120, 0]
    assert abs(obj["width_m"][0] - 3 * 2.0 / INTR.fx) < 1e-3


def test_bad_threshold_and_shard(tmp_path: Path) -> None:
    synthetic_store(tmp_path / "s.zarr", n=1)
    store = open_store(tmp_path / "s.zarr", "a")
    with pytest.raises(LabelError, match="max-width-m"):
        label_auto(store, max_width_m=-1)
    with pytest.raises(Exception, match="nope"):
        label_auto(store, shard_id="nope")


def test_interrupted_rewrite_leaves_old_labels(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    synthetic_store(tmp_path / "s.zarr", n=2)
    before = tree_digest(tmp_path / "s.zarr")
    store = open_store(tmp_path / "s.zarr", "a")
    obj = store.shard("rec").objects()

    def killed(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(rewrite_module, "write_objects", killed)
    inst = np.zeros((2, 270, 480), np.uint16)
    with pytest.raises(KeyboardInterrupt):
        rewrite_labels(store, "rec", objects=obj | {"thin": ~obj["thin"]}, instances=inst)
    assert tree_digest(tmp_path / "s.zarr") == before
    monkeypatch.undo()
    depth_before = store.shard("rec").read(["depth"])["depth"]
    rewrite_labels(store, "rec", objects=obj | {"thin": np.zeros_like(obj["thin"])})
    again = open_store(tmp_path / "s.zarr").shard("rec")
    np.testing.assert_array_equal(again.read(["depth"])["depth"], depth_before)
    assert not again.objects()["thin"].any() and again.attrs["labeled"] is False
    assert store.stale_staging() == []


def real_store(path: Path, n: int = 3):
    """A 'realsense' shard of synthetic frames: frame 0 labeled, the rest unlabeled."""
    store = create_store(path)
    frames = synthetic_frames(n, seed=5, fx=INTR.fx)
    with ShardWriter(store, "cam", source=Source("realsense", "x", SHA), sequence="cam", intrinsics=INTR) as w:
        for i, f in enumerate(frames):
            w.append(f.depth_m, timestamp_ns=i, instances=f.instances if i == 0 else None)
        k = frames[0].thin_ids[0]
        w.add_object(0, k, pixels=int((frames[0].instances == k).sum()), width_m=0.03, thin=True, label="rod")
        w.commit()
    return store, frames


def test_proposals_on_unlabeled_real_frames(tmp_path: Path) -> None:
    store, frames = real_store(tmp_path / "s.zarr")
    before = store.shard("cam").read(["instances"])["instances"]
    report = propose(store)
    assert report.total("proposals") > 0 and report.total("frames") == 2
    shard = open_store(tmp_path / "s.zarr").shard("cam")
    obj = shard.objects()
    inst = shard.read(["instances"])["instances"]
    np.testing.assert_array_equal(inst[0], before[0])  # ground truth untouched
    prop = obj["label"] == PROPOSED_LABEL
    assert set(obj["frame"][prop].tolist()) <= {1, 2} and not obj["thin"][prop].any()
    assert obj["thin"][~prop].tolist() == [True] and shard.labeled_frames() == 1
    for f in (1, 2):  # most rod pixels are proposed
        rods = np.isin(frames[f].instances, frames[f].thin_ids)
        assert ((inst[f] > 0) & rods).sum() > 0.8 * rods.sum()
    for f, k, p in zip(obj["frame"][prop], obj["instance"][prop], obj["pixels"][prop], strict=True):
        assert (inst[f] == k).sum() == p
    assert (obj["width_m"][prop] < 0.05).all()
    plain = shard_weights(shard)
    assert (plain[1:] == 1).all() and (plain[0] > 1).any()
    with_props = shard_weights(shard, include_proposals=True)
    assert (with_props[1:] > 1).any()
    np.testing.assert_array_equal(with_props[0], plain[0])
    n_props = int(prop.sum())
    propose(store)  # again: replaces, does not add
    obj2 = open_store(tmp_path / "s.zarr").shard("cam").objects()
    assert int((obj2["label"] == PROPOSED_LABEL).sum()) == n_props


def test_proposals_skip_labeled_frames_of_any_source(tmp_path: Path) -> None:
    synthetic_store(tmp_path / "s.zarr", n=2)  # simulated frames with their labels
    before = tree_digest(tmp_path / "s.zarr")
    report = propose(open_store(tmp_path / "s.zarr", "a"))
    assert report.shards == {"rec": {"frames": 0, "proposals": 0}}
    assert tree_digest(tmp_path / "s.zarr") == before


def test_proposals_on_simulated_frames_whose_labels_were_withheld(tmp_path: Path) -> None:
    store = synthetic_store(tmp_path / "s.zarr", n=2, labels=False)
    assert propose(store).total("proposals") > 0
    obj = open_store(tmp_path / "s.zarr").shard("rec").objects()
    assert (obj["label"] == PROPOSED_LABEL).all() and set(obj["frame"].tolist()) == {0, 1}


def test_blockwise_rewrite_over_several_zarr_shards(tmp_path: Path) -> None:
    store = create_store(tmp_path / "s.zarr", height=12, width=16)
    rng = np.random.default_rng(0)
    depth = rng.uniform(1.0, 5.0, (70, 12, 16)).astype(np.float32)
    depth[:, 0, 0] = 0.0  # one invalid pixel per frame
    with ShardWriter(store, "a", source=Source("realsense", "x", SHA), sequence="a", intrinsics=INTR) as w:
        for i in range(70):
            w.append(depth[i], timestamp_ns=i)
        w.commit()
    seen: list[tuple[int, int]] = []

    def relabel(block: int, inst: np.ndarray) -> np.ndarray:
        seen.append((block, len(inst)))
        frames = np.arange(block * 64, block * 64 + len(inst), dtype=np.uint16)
        return np.broadcast_to(frames[:, None, None] % 7 + 1, inst.shape).copy()

    rows = {
        "frame": [65],
        "instance": [65 % 7 + 1],
        "pixels": [191],
        "width_m": [1.0],
        "thin": [True],
        "label": ["wall"],
    }
    rewrite_labels(store, "a", objects=lambda: rows, instances=relabel)
    assert seen == [(0, 64), (1, 6)]
    shard = open_store(tmp_path / "s.zarr").shard("a")
    inst = shard.read(["instances"])["instances"]
    assert (inst[:, 0, 0] == 0).all()  # cleared where depth is invalid
    np.testing.assert_array_equal(inst[:, 5, 5], np.arange(70) % 7 + 1)
    assert shard.attrs["labeled"] is True and shard.objects()["frame"].tolist() == [65]


def test_killed_before_publish_leaves_old_labels(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    synthetic_store(tmp_path / "s.zarr", n=2)
    shards_before = tree_digest(tmp_path / "s.zarr" / "shards")
    store = open_store(tmp_path / "s.zarr", "a")
    obj = store.shard("rec").objects()

    def killed(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt  # the process dies with the new labels staged, unpublished

    monkeypatch.setattr(staging_module, "publish", killed)
    with pytest.raises(KeyboardInterrupt):
        rewrite_labels(
            store,
            "rec",
            objects=obj | {"thin": np.zeros_like(obj["thin"])},
            instances=np.zeros((2, 270, 480), np.uint16),
        )
    assert tree_digest(tmp_path / "s.zarr" / "shards") == shards_before
    assert len(store.stale_staging()) == 1  # invisible to readers
    shard = open_store(tmp_path / "s.zarr").shard("rec")
    np.testing.assert_array_equal(shard.objects()["thin"], obj["thin"])
    assert shard.read(["instances"])["instances"].any()
