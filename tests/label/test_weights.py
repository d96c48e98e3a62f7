from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from depthkit.label import PROPOSED_LABEL, LabelError, WeightConfig, shard_weights, thin_instance_ids, thin_weights
from depthkit.label.weights import pool_batch_weights
from depthkit.store import open_store
from tests.label.helpers import synthetic_store


def transcription(inst: np.ndarray, thin_ids: set[int], w_const: float, nu_min: float, p_min: int) -> np.ndarray:
    """The paper's formula, pixel by pixel."""
    out = np.ones(inst.shape, np.float32)
    for k in np.unique(inst):
        if k == 0 or int(k) not in thin_ids:
            continue
        p_k = int((inst == k).sum())
        if p_k > p_min:
            out[inst == k] = max(np.float32(w_const) / np.float32(p_k), np.float32(nu_min))
    return out


@settings(max_examples=80, deadline=None)
@given(
    inst=hnp.arrays(
        np.uint16, st.tuples(st.integers(1, 3), st.integers(1, 24), st.integers(1, 24)), elements=st.integers(0, 6)
    ),
    thin_sets=st.lists(st.sets(st.integers(0, 8)), min_size=3, max_size=3),
    w_const=st.floats(1.0, 10000.0),
    nu_min=st.floats(0.5, 50.0),
    p_min=st.integers(0, 60),
)
def test_matches_transcription_per_image(inst, thin_sets, w_const, nu_min, p_min) -> None:
    thin = thin_sets[: inst.shape[0]]
    got = thin_weights(inst, thin, w_const=w_const, nu_min=nu_min, p_min=p_min)
    assert got.dtype == np.float32 and got.shape == inst.shape
    for b in range(inst.shape[0]):
        expect = transcription(inst[b], thin[b], w_const, nu_min, p_min)
        np.testing.assert_allclose(got[b], expect, rtol=1e-6)
        single = thin_weights(inst[b], sorted(thin[b]), w_const=w_const, nu_min=nu_min, p_min=p_min)
        np.testing.assert_allclose(single, expect, rtol=1e-6)


def test_per_image_not_batch_pooled() -> None:
    inst = np.zeros((2, 20, 20), np.uint16)
    inst[0, :, :3] = 1  # 60 pixels
    inst[1, :, :3] = 1  # 60 more in the other image: pooled would be 120
    w = thin_weights(inst, [{1}, {1}])
    assert np.allclose(w[inst == 1], 6000 / 60)


def test_edge_cases() -> None:
    inst = np.zeros((30, 30), np.uint16)
    inst[:4, :10] = 7  # 40 pixels == p_min -> weight 1
    inst[10:15, :10] = 8  # 50 pixels, thin -> 6000/50 = 120
    inst[20:, :] = 9  # 300 pixels, thin -> max(20, 15) = 20
    inst[16:20, :11] = 3  # 44 pixels, not thin -> 1
    w = thin_weights(inst, [7, 8, 9])
    assert (w[inst == 7] == 1).all()
    assert np.allclose(w[inst == 8], 120.0)
    assert np.allclose(w[inst == 9], 20.0)
    assert (w[inst == 3] == 1).all() and (w[inst == 0] == 1).all()
    big = np.zeros((100, 100), np.uint16)
    big[:, :] = 1  # 10000 pixels -> 0.6, clamped to nu_min
    assert np.allclose(thin_weights(big, [1]), 15.0)
    assert (thin_weights(np.zeros((0, 5, 5), np.uint16), []) == 1).all()
    assert thin_weights(np.zeros((0, 5, 5), np.uint16), []).shape == (0, 5, 5)
    assert (thin_weights(np.zeros((8, 8), np.uint16), [1, 2]) == 1).all()  # thin ids absent from the image
    assert (thin_weights(inst, [0]) == 1).all()  # background is never thin


def test_ids_up_to_65535_and_boolean_lookups() -> None:
    inst = np.zeros((2, 32, 32), np.uint16)
    inst[0, :10, :10] = 65535
    inst[1, :10, :10] = 65534
    inst[1, 20:, 20:] = 65535
    lookup = np.zeros(65536, bool)
    lookup[65535] = True
    w = thin_weights(inst, lookup)
    assert np.allclose(w[0][inst[0] == 65535], 60.0)
    assert np.allclose(w[1][inst[1] == 65535], max(6000 / 144, 15))
    assert (w[1][inst[1] == 65534] == 1).all()
    per_frame = np.zeros((2, 65536), bool)
    per_frame[1, 65534] = True
    w2 = thin_weights(inst, per_frame)
    assert (w2[0] == 1).all() and np.allclose(w2[1][inst[1] == 65534], 60.0)
    with pytest.raises(LabelError, match="rows"):
        thin_weights(inst, np.zeros((3, 10), bool))
    with pytest.raises(LabelError, match="thin-id lists"):
        thin_weights(inst, [[1]])


def test_config_is_validated() -> None:
    with pytest.raises(LabelError):
        WeightConfig(w_const=0)


def test_shard_weights_use_proposals_only_when_asked(tmp_path) -> None:
    store = synthetic_store(tmp_path / "s.zarr", n=2)
    shard = open_store(tmp_path / "s.zarr").shard("rec")
    inst = shard.read(["instances"])["instances"]
    obj = shard.objects()
    w = shard_weights(shard)
    thin = obj["thin"]
    expect = thin_weights(inst, [set(obj["instance"][(obj["frame"] == f) & thin].tolist()) for f in range(2)])
    np.testing.assert_array_equal(w, expect)
    assert (w > 1).any()
    np.testing.assert_array_equal(shard_weights(shard, 1, 2), expect[1:])
    assert store.shard("rec").objects()["label"][0] in ("rod", "box")


def test_thin_instance_ids_per_frame() -> None:
    """Ground truth always, proposals only when asked; id 0 never; frames outside the range dropped."""
    objects = {
        "frame": np.array([0, 0, 0, 1, 2, 2, 3, 5], np.int32),
        "instance": np.array([3, 1, 0, 2, 4, 4, 1, 1], np.uint16),
        "thin": np.array([True, True, True, False, True, True, False, True]),
        "label": np.array(["rod", "wire", "rod", PROPOSED_LABEL, "rod", "rod", PROPOSED_LABEL, "rod"], object),
    }
    truth = thin_instance_ids(objects, 0, 4, include_proposals=False)
    assert [t.tolist() for t in truth] == [[1, 3], [], [4], []]
    assert all(t.dtype == np.int64 for t in truth)
    with_props = thin_instance_ids(objects, 1, 4, include_proposals=True)
    assert [t.tolist() for t in with_props] == [[2], [4], [1]]


def test_proposals_count_only_on_frames_without_ground_truth() -> None:
    """`train sevae --proposals`: a frame a person labelled keeps exactly its labels."""
    objects = {
        "frame": np.array([0, 0, 1, 1, 2], np.int32),
        "instance": np.array([1, 2, 3, 4, 5], np.uint16),
        "thin": np.array([True, False, False, False, False]),
        "label": np.array(["rod", PROPOSED_LABEL, "box", PROPOSED_LABEL, PROPOSED_LABEL], object),
    }
    plain = thin_instance_ids(objects, 0, 3, include_proposals=False)
    with_props = thin_instance_ids(objects, 0, 3, include_proposals=True)
    assert [t.tolist() for t in plain] == [[1], [], []]
    # frame 0 (a thin label) and frame 1 (a labelled box, no thin object) ignore their proposals
    assert [t.tolist() for t in with_props] == [[1], [], [5]]


def test_batch_pooling_counts_the_thin_pixels_of_the_whole_batch() -> None:
    """Two images with thin instances of 50 and 100 pixels: per image they weigh 6000/50 = 120
    and 6000/100 = 60; pooled over the batch, as the authors' code does, both weigh 6000/150."""
    inst = np.zeros((2, 20, 20), dtype=np.uint16)
    inst[0, :10, :5] = 1  # 50 pixels
    inst[1, :10, :10] = 1  # 100 pixels
    per_image = thin_weights(inst, [[1], [1]])
    assert per_image[0].max() == 120.0 and per_image[1].max() == 60.0
    pooled = pool_batch_weights(per_image)
    assert np.all(pooled[inst == 1] == 40.0) and np.all(pooled[inst == 0] == 1.0)
    assert pool_batch_weights(per_image, area_scale=4.0).max() == 15.0  # 6000/600 is below nu_min
    torch_pooled = pool_batch_weights(torch.from_numpy(per_image))
    assert torch.equal(torch_pooled, torch.from_numpy(pooled))
    assert np.all(pool_batch_weights(np.ones((2, 3, 3), np.float32)) == 1.0)  # no thin pixels
