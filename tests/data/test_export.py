from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from depthkit.data import ExportDataset, StoreDataset, export_split, make_split, open_export
from depthkit.label import PROPOSED_LABEL, rewrite_labels
from depthkit.store import Store


def _propose_rods(store: Store) -> None:
    """Turn every rod into a machine proposal (not ground-truth thin, label ``proposed``) and
    drop the other rows of its frame: proposals stand on frames without ground truth."""
    for sid in store.shard_ids():
        obj = store.shard(sid).objects()
        rod = np.asarray([str(v) == "rod" for v in obj["label"].tolist()], dtype=bool)
        if not rod.any():
            continue
        keep = rod | ~np.isin(obj["frame"], obj["frame"][rod])
        label = np.asarray(obj["label"], dtype=object)
        label[rod] = PROPOSED_LABEL
        table = obj | {"label": label, "thin": obj["thin"] & ~rod}
        rewrite_labels(store, sid, objects={c: np.asarray(v)[keep] for c, v in table.items()})


@pytest.mark.parametrize("proposals", [False, True])
def test_export_weighs_proposals_as_the_loader_does(split_store: Store, tmp_path: Path, proposals: bool) -> None:
    _propose_rods(split_store)
    make_split(split_store, val=0.2)
    out = export_split(split_store, tmp_path / "train.hdf5", side="train", include_proposals=proposals)
    ds = StoreDataset(split_store.path, "default", "train", include_proposals=proposals)
    ex = ExportDataset(out)
    assert len(ex) == len(ds)
    heavy = 0
    for i in range(len(ds)):
        a, b = ds[i], ex[i]
        assert torch.equal(a["index"], b["index"])
        assert torch.equal(a["weight"], b["weight"])
        heavy += int((b["weight"] > 1).any())
    assert (heavy > 0) == proposals  # only proposals are thin in this store
    with open_export(out) as e:
        assert e.attrs["weighting"]["proposals"] is proposals


def test_export_command_takes_proposals(split_store: Store, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from cli.main import app

    _propose_rods(split_store)
    make_split(split_store, val=0.2)
    out = tmp_path / "val.hdf5"
    r = CliRunner().invoke(app, ["export", split_store.path, str(out), "--side", "val", "--proposals"])
    assert r.exit_code == 0, r.output
    with open_export(out) as e:
        assert e.attrs["weighting"]["proposals"] is True
