"""Where a Table I model keeps thin obstacles and where it loses them: the ablation's diagnostics.

For checkpoints trained on a folder that `table1.py` prepared (and the FFT beside them), on a
copy of its store with every thin label restored from the objects' widths, the thin-pixel MSE
(depth in [0, 1], at the models' size, valid pixels only, as `depthkit eval recon`):

- on training images that carried labels (the frames `table1.py --labeled-share` keeps, same
  `--label-seed`), on training images that did not, and on the validation side;
- on the validation side by distance of the thin pixel (< 3, 3-6, >= 6 m), and on clean
  against noisy renders;
- on noisy renders against their clean twin (the same view rendered without sensor noise):
  on the twin's thin pixels that the noise kept, and on those it dropped (the network's guess
  where the sensor saw nothing);
- and, for the seVAEs, the distance between the latent means of a view's clean and noisy
  renders against the distance between neighbouring clean frames (median over views).

Usage: python experiments/diagnose.py --table1 experiments/out/table1 CKPT [CKPT ...]
       [--out DIR] [--labeled-share 0.333] [--label-seed 0] [--batch 16]
"""

from __future__ import annotations

import argparse
import json
import shutil
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from table1 import SPLIT, share_labels

from depthkit.data import load_split
from depthkit.data.dataset import StoreDataset
from depthkit.data.loader import make_loader
from depthkit.label.weights import WeightConfig
from depthkit.models.fft import fft_baseline
from depthkit.models.input import batch_to_input
from depthkit.models.load import load_model
from depthkit.store import open_store

BANDS = ((0.0, 3.0, "< 3 m"), (3.0, 6.0, "3-6 m"), (6.0, np.inf, ">= 6 m"))


def truth_copy(table1: Path, out: Path, share: float, seed: int) -> tuple[Path, dict[str, set[int]]]:
    """A copy of the folder's store with every thin label, and the frames the share labels."""
    path, marks = out / "truth.zarr", out / "labelled.json"
    if not marks.is_file():
        if path.exists():
            shutil.rmtree(path)
        shutil.copytree(table1 / "store.zarr", path)
        store = open_store(path, "a")
        train = load_split(store, SPLIT).frames(store, "train")
        share_labels(store, train, share, "image", seed)
        labelled = {}
        for sid, _ in train:
            obj = store.shard(sid).objects()
            labelled[sid] = sorted({int(f) for f, t in zip(obj["frame"], obj["thin"], strict=True) if t})
        share_labels(store, train, 1.0, "image", seed)
        marks.write_text(json.dumps(labelled))
    return path, {k: set(v) for k, v in json.loads(marks.read_text()).items()}


class Tally:
    """Squared error and pixel counts per named region."""

    def __init__(self) -> None:
        self.sse: dict[str, float] = defaultdict(float)
        self.n: dict[str, int] = defaultdict(int)

    def add(self, key: str, err: torch.Tensor, mask: torch.Tensor) -> None:
        self.sse[key] += float(err[mask].sum())
        self.n[key] += int(mask.sum())

    def mse(self, key: str) -> float:
        return self.sse[key] / self.n[key] if self.n[key] else float("nan")


def diagnose(path: Path, labelled: dict[str, set[int]], checkpoint: Path | None, batch: int) -> dict[str, float]:
    """The figures of one checkpoint (None: the FFT) on the truth store."""
    store = open_store(path)
    max_depth = store.meta.max_depth_m
    noisy = {
        sid: bool(store.shard(sid).attrs["extra"]["config"]["sensor_noise"])
        for sid in store.shard_ids()
        if store.shard(sid).kind == "sim"
    }
    model = load_model(checkpoint)[0].eval() if checkpoint is not None else None
    hw = model.size if model is not None else (135, 240)
    tally = Tally()
    twins: dict[tuple[str, int, bool], dict[str, torch.Tensor]] = {}
    for side in ("train", "val"):
        ds = StoreDataset(path, SPLIT, side, weights=WeightConfig(p_min=0))
        for b in make_loader(ds, batch_size=batch, workers=0, shuffle=False):
            x, valid, weight = batch_to_input(b, hw, torch.device("cpu"))
            thin = (weight > 1) & valid
            with torch.no_grad():
                if model is None:
                    mu, r = None, fft_baseline(x[:, 0]).unsqueeze(1)
                else:
                    mu = model.encode(x)
                    r = torch.sigmoid(model.decode(mu))
            err = (x - r).pow(2)
            for j, (k, f) in enumerate(b["index"].tolist()):
                sid = ds.shard_ids[k]
                if sid not in noisy:
                    continue
                where = "train labelled" if f in labelled.get(sid, ()) else "train unlabelled"
                where = "val" if side == "val" else where
                tally.add(f"thin, {where}", err[j], thin[j])
                if side != "val":
                    continue
                render = "noisy" if noisy[sid] else "clean"
                tally.add("entire, val", err[j], valid[j])
                tally.add(f"thin, val {render}", err[j], thin[j])
                tally.add(f"entire, val {render}", err[j], valid[j])
                depth = x[j] * max_depth
                for lo, hi, name in BANDS:
                    tally.add(f"thin, val {name}", err[j], thin[j] & (depth >= lo) & (depth < hi))
                seq = str(store.shard(sid).attrs["sequence"])
                twins[(seq, f, noisy[sid])] = {
                    "x": x[j],
                    "thin": thin[j],
                    "valid": valid[j],
                    "r": r[j],
                    "mu": mu[j] if mu is not None else None,
                }
    near, apart = [], []
    for (seq, f, is_noisy), noisy_item in twins.items():
        clean = twins.get((seq, f, False))
        if not is_noisy or clean is None:
            continue
        err = (noisy_item["r"] - clean["x"]).pow(2)
        tally.add("twin thin, noise kept", err, clean["thin"] & noisy_item["valid"])
        tally.add("twin thin, noise dropped", err, clean["thin"] & ~noisy_item["valid"])
        after = twins.get((seq, f + 1, False))
        if noisy_item["mu"] is not None and after is not None:
            near.append(float((noisy_item["mu"] - clean["mu"]).norm()))
            apart.append(float((after["mu"] - clean["mu"]).norm()))
    keys = sorted(tally.n)
    figures = {k: tally.mse(k) for k in keys}
    dropped, kept = tally.n["twin thin, noise dropped"], tally.n["twin thin, noise kept"]
    figures["twin thin pixels the noise dropped (share)"] = dropped / max(dropped + kept, 1)
    if near:
        figures["mu distance, clean vs noisy render of a view (median)"] = float(np.median(near))
        figures["mu distance, neighbouring clean frames (median)"] = float(np.median(apart))
        figures["mu distance ratio, clean-noisy / neighbours (median of ratios)"] = float(
            np.median(np.asarray(near) / np.maximum(np.asarray(apart), 1e-9))
        )
    return figures


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--table1", required=True, help="a folder prepared by experiments/table1.py")
    ap.add_argument("checkpoints", nargs="+", help="seVAE / vanilla VAE checkpoints trained on it")
    ap.add_argument("--out", default="")
    ap.add_argument("--labeled-share", type=float, default=1 / 3)
    ap.add_argument("--label-seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=16)
    args = ap.parse_args()
    out = Path(args.out or f"{args.table1}/diagnose")
    out.mkdir(parents=True, exist_ok=True)
    path, labelled = truth_copy(Path(args.table1), out, args.labeled_share, args.label_seed)
    columns: dict[str, dict[str, float]] = {}
    for name, ckpt in [("FFT", None), *((Path(c).parent.name, Path(c)) for c in args.checkpoints)]:
        done = out / f"{name}.json"  # kept: a run again adds checkpoints without redoing these
        if not done.is_file() or (ckpt is not None and done.stat().st_mtime < ckpt.stat().st_mtime):
            done.write_text(json.dumps(diagnose(path, labelled, ckpt, args.batch)))
            print(f"{name}: done", flush=True)
        columns[name] = json.loads(done.read_text())
    rows = sorted({k for c in columns.values() for k in c})
    lines = ["| figure | " + " | ".join(columns) + " |", "| --- |" + " --- |" * len(columns)]
    for row in rows:
        cells = [f"{c[row]:.4g}" if row in c and np.isfinite(c[row]) else "" for c in columns.values()]
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    md = "\n".join(lines) + "\n"
    (out / "diagnose.md").write_text(md)
    (out / "diagnose.json").write_text(json.dumps(columns, indent=1))
    print(md)


if __name__ == "__main__":
    main()
