from __future__ import annotations

import csv
from pathlib import Path

import cv2
import pytest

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
    assert cv2.imread(str(tmp_path / "ev" / "recon.png")) is not None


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
    fig = cv2.imread(str(tmp_path / "ev" / "recon.png"))
    assert fig is not None and fig.shape[1] > 4 * 240  # input, FFT, vanilla, seVAE per row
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
