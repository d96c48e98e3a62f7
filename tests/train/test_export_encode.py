from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import pytest
import torch

from depthkit.data import StoreDataset
from depthkit.errors import StoreError
from depthkit.models.export import export_encoder, run_onnx
from depthkit.models.latents import LATENT_ARRAY, encode_store, read_latents
from depthkit.models.load import load_model
from depthkit.store import open_store
from depthkit.train import TrainResult


def test_onnx_encoder_matches_pytorch(trained: TrainResult, tmp_path: Path) -> None:
    report = export_encoder(trained.checkpoint, tmp_path / "enc.onnx", torchscript=True)
    assert report.max_abs_diff < 1e-4
    onnx.checker.check_model(str(report.onnx))
    model, _ = load_model(trained.checkpoint)
    x = torch.rand(1, 1, 135, 240, generator=torch.Generator().manual_seed(5))
    got = run_onnx(report.onnx, x.numpy())  # batch 1: the batch axis is dynamic
    np.testing.assert_allclose(got, model.encode(x).detach().numpy(), atol=1e-4)
    assert report.torchscript is not None
    ts = torch.jit.load(str(report.torchscript))
    torch.testing.assert_close(ts(x), model.encode(x), atol=1e-5, rtol=1e-5)


def test_encode_writes_each_frames_mu(tiny_store: Path, trained: TrainResult, tmp_path: Path) -> None:
    store = tmp_path / "s.zarr"
    shutil.copytree(tiny_store, store)
    with pytest.raises(StoreError, match="no latents"):
        read_latents(store, open_store(store).shard_ids()[0])
    done = dict(encode_store(store, trained.checkpoint, batch=5, precision="fp32"))  # compared with fp32 below
    st = open_store(store)
    assert set(done) == set(st.shard_ids())
    assert st.stale_staging() == []
    model, _ = load_model(trained.checkpoint)
    for sid in st.shard_ids():
        lat = read_latents(store, sid)
        assert lat.shape == (st.shard(sid).n_frames, 128)
        ds = StoreDataset(store, None, shard_ids=[sid])
        x = torch.stack([ds[i]["depth"] for i in range(len(ds))])
        np.testing.assert_allclose(lat, model.encode(x).detach().numpy(), atol=1e-5)
        attrs: Any = dict(st.shard(sid).array(LATENT_ARRAY).attrs)["depthkit"]
        assert attrs["model"] == "sevae" and attrs["size"] == "135x240"
        assert st.shard(sid).has("depth") and st.shard(sid).has("instances")
    # encoding again replaces the latents
    again = dict(encode_store(store, trained.checkpoint))
    assert again == done
