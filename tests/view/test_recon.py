from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cli.main import app
from depthkit.data import StoreDataset, make_split
from depthkit.label.weights import WeightConfig
from depthkit.models import fft_baseline
from depthkit.store import create_store
from depthkit.view import read_rrd
from depthkit.view.recon import method_entity

from .conftest import H, W, add_shard


@pytest.fixture
def split_store(tmp_path: Path) -> Path:
    store = create_store(tmp_path / "s.zarr", height=H, width=W)
    for i in range(4):
        add_shard(store, f"seq{i}", 4, color=i % 2 == 0)
    make_split(store, name="default", val=0.5, seed=0)
    return tmp_path / "s.zarr"


def test_input_and_reconstructions_side_by_side(split_store: Path, tmp_path: Path) -> None:
    rrd = tmp_path / "recon.rrd"
    result = CliRunner().invoke(app, ["eval", "recon", str(split_store), "--fft", "--rrd", str(rrd)])
    assert result.exit_code == 0, result.output
    assert f"wrote {rrd}" in result.output
    t = read_rrd(rrd, "image")
    ds = StoreDataset(split_store, "default", "val", weights=WeightConfig(p_min=0))
    groups = {"simulated" if k == "sim" else "real" for k in ds.kinds}
    for g in groups:
        for part in ("input", "thin", "FFT"):
            assert f"/recon/{g}/{part}" in t.entities()
    g = "simulated" if "simulated" in groups else "real"
    n = sum(("simulated" if ds.kinds[int(ds[i]["index"][0])] == "sim" else "real") == g for i in range(len(ds)))
    assert t.rows(f"/recon/{g}/input", "DepthImage:buffer") == list(range(n))
    first = next(ds[i] for i in range(len(ds)) if (ds.kinds[int(ds[i]["index"][0])] == "sim") == (g == "simulated"))
    got = t.image(f"/recon/{g}/input", "DepthImage", 0)
    np.testing.assert_allclose(got, first["depth"][0].numpy() * 10.0, rtol=1e-6)
    fft = t.image(f"/recon/{g}/FFT", "DepthImage", 0)
    expect = torch.clamp(fft_baseline(first["depth"]), 0, 1)[0].numpy() * 10.0
    np.testing.assert_allclose(fft, expect, rtol=1e-5, atol=1e-5)
    thin = t.image(f"/recon/{g}/thin", "SegmentationImage", 0)
    assert thin[3, 5] == 1 and thin[12, 22] == 0  # the rod, not the box


def test_method_names_become_entity_names() -> None:
    assert method_entity("seVAE (run)") == "seVAE_run"
    assert method_entity("vanilla-VAE (vae) #2") == "vanilla-VAE_vae_2"
