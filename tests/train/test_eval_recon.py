from __future__ import annotations

import csv
from pathlib import Path

import pytest
from PIL import Image

from depthkit.errors import InputError
from depthkit.eval import evaluate_recon
from depthkit.eval.recon import FFT
from depthkit.models import fft_baseline
from depthkit.models.load import load_model
from depthkit.train import SeVAEConfig, TrainResult, train_sevae


def test_fft_only_table_matches_a_direct_computation(tiny_store: Path, tmp_path: Path) -> None:
    from depthkit.data import StoreDataset
    from depthkit.label.weights import WeightConfig

    res = evaluate_recon(tiny_store, split="default", side="val", fft=True, out=tmp_path / "ev")
    ds = StoreDataset(tiny_store, "default", "val", weights=WeightConfig(p_min=0))
    per_group: dict[str, list[float]] = {}
    thin_sse: dict[str, float] = {}
    thin_n: dict[str, int] = {}
    for i in range(len(ds)):
        it = ds[i]
        g = "simulated" if ds.kinds[int(it["index"][0])] == "sim" else "real"
        err = (it["depth"][0] - fft_baseline(it["depth"])[0]).pow(2)
        v = it["valid"][0]
        thin = (it["weight"][0] > 1) & v
        per_group.setdefault(g, []).extend(err[v].double().tolist())
        thin_sse[g] = thin_sse.get(g, 0.0) + float(err[thin].double().sum())
        thin_n[g] = thin_n.get(g, 0) + int(thin.sum())
    for g, errs in per_group.items():
        assert res.value(g, FFT, "entire image") == pytest.approx(sum(errs) / len(errs), rel=1e-4)
        assert thin_n[g] > 0
        assert res.value(g, FFT, "semantic pixels") == pytest.approx(thin_sse[g] / thin_n[g], rel=1e-4)
    rows = list(csv.DictReader((tmp_path / "ev" / "recon.csv").read_text().splitlines()))
    assert len(rows) == 2 * len(per_group)
    assert "MSE over" in (tmp_path / "ev" / "recon.md").read_text()
    with Image.open(tmp_path / "ev" / "recon.png") as im:  # 3 rows of input and FFT, a colour bar in metres
        assert im.size == (2 * 250 + 150, 3 * (round(250 * 135 / 240) + 24) + 70)
        assert im.text["Title"].startswith("Reconstructions") and "FFT" in im.text["Description"]


def test_recon_figure_carries_its_caption(tiny_store: Path, tmp_path: Path) -> None:
    """A caption (the demo's: its models trained a few epochs only) goes under the rows and into the metadata."""
    caption = "The models were trained for 6 epochs only, so blurry reconstructions are expected."
    out = tmp_path / "ev"
    evaluate_recon(tiny_store, split="default", side="val", fft=True, out=out, figure_rows=1, caption=caption)
    with Image.open(tmp_path / "ev" / "recon.png") as im:
        assert im.size == (2 * 250 + 150, 1 * (round(250 * 135 / 240) + 24) + 70 + 2 * 20)  # the caption's 2 lines
        assert caption in im.text["Description"]


def test_train_then_compare_vanilla_and_sevae(tiny_store: Path, trained: TrainResult, tmp_path: Path) -> None:
    se = trained
    va = train_sevae(
        SeVAEConfig(store=str(tiny_store), out=str(tmp_path / "va"), epochs=1, batch=8, workers=0, vanilla=True)
    )
    res = evaluate_recon(
        tiny_store,
        split="default",
        side="val",
        checkpoints=[va.checkpoint, se.checkpoint],
        fft=True,
        out=tmp_path / "ev",
    )
    assert res.methods == [FFT, "vanilla-VAE (va)", "seVAE (se)"]
    assert {r.group for r in res.rows} == {"simulated", "real"}
    assert all(r.pixels > 0 and r.mse >= 0 for r in res.rows)
    with Image.open(tmp_path / "ev" / "recon.png") as im:  # input, FFT, vanilla, seVAE per row
        assert im.size[0] == 4 * 250 + 150 and "vanilla-VAE (va), seVAE (se)" in im.text["Description"]
    # the table's model numbers are those of the model's own reconstructions
    from depthkit.data import StoreDataset
    from depthkit.label.weights import WeightConfig

    model, _ = load_model(se.checkpoint)
    ds = StoreDataset(tiny_store, "default", "val", weights=WeightConfig(p_min=0))
    sse, n = 0.0, 0
    for i in range(len(ds)):
        it = ds[i]
        if ds.kinds[int(it["index"][0])] != "sim":
            continue
        err = (it["depth"] - model.reconstruct(it["depth"][None])[0]).pow(2)
        sse += float(err[it["valid"]].double().sum())
        n += int(it["valid"].sum())
    assert res.value("simulated", "seVAE (se)", "entire image") == pytest.approx(sse / n, rel=1e-4)


def test_needs_something_to_evaluate(tiny_store: Path) -> None:
    with pytest.raises(InputError):
        evaluate_recon(tiny_store, fft=False)


def test_thin_pixels_are_the_valid_thin_pixels_at_the_models_size(tmp_path: Path) -> None:
    """A rod whose pixels the sensor dropped is no semantic pixel once the frame is shrunk to
    the model's size: its footprints take the background's depth, not the rod's."""
    import numpy as np

    from depthkit.data import make_split
    from depthkit.geometry import Intrinsics
    from depthkit.store import ShardWriter, Source, create_store

    store = create_store(tmp_path / "s.zarr", height=36, width=48)
    for name, dropped in (("kept", False), ("dropped", True)):
        with ShardWriter(
            store,
            name,
            source=Source("sim", f"test://{name}", "0" * 64),
            sequence=name,
            intrinsics=Intrinsics(50, 50, 24, 18),
        ) as wr:
            for f in range(2):
                depth = np.full((36, 48), 5.0, np.float32)
                inst = np.zeros((36, 48), np.uint16)
                inst[2:32, 5] = 1  # a one-pixel rod in front of the background
                depth[inst == 1] = 1.0
                valid = np.ones((36, 48), bool)
                if dropped:
                    valid[inst == 1] = False
                wr.add_object(f, 1, pixels=30, width_m=0.02, thin=True, label="rod")
                wr.append(depth, timestamp_ns=f, valid=valid, instances=inst)
            wr.commit()
    make_split(store, name="all", val=0.99, seed=0)
    res = evaluate_recon(store.path, split="all", side="val", fft=True, size="18x24")
    (thin,) = [r for r in res.rows if r.region == "semantic pixels"]
    assert thin.images == 4 and thin.pixels == 2 * 15  # the kept rod's two frames only: 15 rows each
