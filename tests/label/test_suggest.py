from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from depthkit.label import PROPOSED_LABEL, LabelError, propose
from depthkit.label.suggest import SuggestConfig, suggest_frames
from depthkit.samples.frames import synthetic_frames
from depthkit.store import ShardWriter, Source, Store, create_store, open_store
from tests.conftest import tree_digest
from tests.label.helpers import INTR, SHA


def recordings(path: Path, n: int = 12) -> Store:
    """Two 'realsense' shards of synthetic frames with proposals; frames 0 and 5 of 'a' hand-labelled."""
    store = create_store(path)
    for sid, seed in (("a", 1), ("b", 2)):
        frames = synthetic_frames(n, seed=seed, fx=INTR.fx)
        with ShardWriter(store, sid, source=Source("realsense", sid, SHA), sequence=sid, intrinsics=INTR) as w:
            for i, f in enumerate(frames):
                hand = sid == "a" and i in (0, 5)
                w.append(f.depth_m, timestamp_ns=i, instances=f.instances if hand else None)
                if hand:
                    k = f.thin_ids[0]
                    w.add_object(i, k, pixels=int((f.instances == k).sum()), width_m=0.03, thin=True, label="rod")
            w.commit()
    propose(store)
    return open_store(path, "a")


def test_suggestions_are_unlabelled_spread_and_seeded(tmp_path: Path) -> None:
    store = recordings(tmp_path / "s.zarr")
    cfg = SuggestConfig(count=6, seed=3, min_gap=3)
    chosen = suggest_frames(store, cfg)
    assert len(chosen) == 6
    assert all(not (c.shard == "a" and c.frame in (0, 5)) for c in chosen)
    assert [c.shard for c in chosen[:2]] in (["a", "b"], ["b", "a"])  # shards take turns
    for sid in ("a", "b"):
        picked = sorted(c.frame for c in chosen if c.shard == sid)
        assert all(b - a >= 3 for a, b in itertools.pairwise(picked))
    assert suggest_frames(store, cfg) == chosen
    assert all(c.proposals > 0 for c in chosen)  # these frames all hold rods


def test_no_proposals_to_rank_is_one_clear_error(tmp_path: Path) -> None:
    store = create_store(tmp_path / "s.zarr")
    frames = synthetic_frames(2, seed=0, fx=INTR.fx)
    with ShardWriter(store, "a", source=Source("realsense", "a", SHA), sequence="a", intrinsics=INTR) as w:
        for i, f in enumerate(frames):
            w.append(f.depth_m, timestamp_ns=i)
        w.commit()
    with pytest.raises(LabelError, match="--propose"):
        suggest_frames(open_store(tmp_path / "s.zarr"), SuggestConfig(count=1))


def test_pre_annotations_round_trip_through_the_labeling_tool_folder(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    recordings(path)
    out = tmp_path / "to-label"
    runner = CliRunner()
    result = runner.invoke(
        app, ["label", "suggest", str(path), "--count", "4", "--out", str(out), "--seed", "1", "--min-gap", "2"]
    )
    assert result.exit_code == 0, result.output
    doc = json.loads((out / "annotations" / "instances_default.json").read_text())
    assert len(doc["images"]) == 4 and len(list((out / "images").glob("*.png"))) == 4
    cats = {c["id"]: c["name"] for c in doc["categories"]}
    assert doc["annotations"] and all(cats[a["category_id"]] == PROPOSED_LABEL for a in doc["annotations"])
    # read back unchanged (nobody corrected anything): proposals stay proposals, pixel for pixel
    before = {sid: open_store(path).shard(sid).read(["instances"])["instances"] for sid in ("a", "b")}
    result = runner.invoke(app, ["label", "import", str(path), str(out / "annotations" / "instances_default.json")])
    assert result.exit_code == 0, result.output
    for sid in ("a", "b"):
        shard = open_store(path).shard(sid)
        obj = shard.objects()
        after = shard.read(["instances"])["instances"]
        for image in doc["images"]:
            stem = image["file_name"].rsplit(".", 1)[0]
            if not stem.startswith(f"{sid}__f"):
                continue
            f = int(stem.split("__f")[1])
            rows = obj["frame"] == f
            assert set(obj["label"][rows]) == {PROPOSED_LABEL} and not obj["thin"][rows].any()
            np.testing.assert_array_equal(after[f] > 0, before[sid][f] > 0)


def test_cli_refuses_an_unknown_shard_and_leaves_the_store(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    recordings(path, n=4)
    digest = tree_digest(path)
    result = CliRunner().invoke(app, ["label", "suggest", str(path), "--out", str(tmp_path / "o"), "--shard", "nope"])
    assert result.exit_code == 2 and "nope" in result.output and "Traceback" not in result.output
    assert tree_digest(path) == digest


def test_a_large_reconstruction_error_ranks_a_frame_up(tmp_path: Path) -> None:
    store = recordings(tmp_path / "s.zarr")
    cfg = SuggestConfig(count=4, seed=0, min_gap=3)
    plain = suggest_frames(store, cfg, ["b"])
    late = max(range(12), key=lambda f: f not in {c.frame for c in plain})  # a frame not picked before
    errors = {("b", f): 1.0 for f in range(12)} | {("b", late): 50.0}
    chosen = suggest_frames(store, cfg, ["b"], errors)
    assert chosen[0].frame == late and chosen[0].error == 50.0  # over the median, 1.0
    assert all(c.error == 1.0 for c in chosen[1:])
    assert suggest_frames(store, cfg, ["b"], {}) == plain  # no errors: the proposals alone rank


def test_proposal_errors_cover_the_unlabelled_frames_with_proposals(tmp_path: Path) -> None:
    import torch

    from depthkit.eval.proposal_error import proposal_errors
    from depthkit.models.checkpoint import save_checkpoint
    from depthkit.models.sevae import SeVAE, SeVAEModelConfig

    path = tmp_path / "s.zarr"
    store = recordings(path, n=6)
    torch.manual_seed(0)
    state = {"model_config": SeVAEModelConfig(size="36x64").to_dict(), "model": SeVAE(36, 64).state_dict()}
    ckpt = save_checkpoint(tmp_path / "m.pt", state)
    seen: list[tuple[int, int]] = []
    errors = proposal_errors(path, ckpt, batch=4, on_batch=lambda done, total: seen.append((done, total)))
    proposed = set()
    for sid in ("a", "b"):
        obj = store.shard(sid).objects()
        proposed |= {(sid, int(f)) for f, lab in zip(obj["frame"], obj["label"], strict=True) if lab == PROPOSED_LABEL}
    assert set(errors) == proposed - {("a", 0), ("a", 5)} and proposed - set(errors) <= {("a", 0), ("a", 5)}
    assert all(0 < e < 1 for e in errors.values())  # depth in [0, 1]
    assert seen[-1] == (len(errors), len(errors))
    result = CliRunner().invoke(
        app, ["label", "suggest", str(path), "--count", "2", "--out", str(tmp_path / "o"), "--model", str(ckpt)]
    )
    assert result.exit_code == 0, result.output
    assert "x the median" in result.output
