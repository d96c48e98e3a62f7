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

Validation MSE and its ratios to the `--reference` run (the vanilla VAE) and to the FFT come
with 95 % block-bootstrap intervals over the validation frames.

Usage: python experiments/diagnose.py --table1 experiments/out/table1 CKPT [CKPT ...]
       [--out DIR] [--labeled-share 0.333] [--label-seed 0] [--batch 16] [--reference vae]
"""

from __future__ import annotations

import argparse
import json
import shutil
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from table1 import SPLIT, share_labels

from depthkit.data import load_split
from depthkit.data.dataset import StoreDataset
from depthkit.data.loader import make_loader
from depthkit.figures import new_figure, save_figure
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


def diagnose(
    path: Path, labelled: dict[str, set[int]], checkpoint: Path | None, batch: int
) -> tuple[dict[str, float], dict[str, list[float]]]:
    """The figures of one checkpoint (None: the FFT) on the truth store, and per validation
    frame ("shard:frame") its thin and entire-image squared error sums and pixel counts."""
    store = open_store(path)
    max_depth = store.meta.max_depth_m
    sims = [store.shard(sid) for sid in store.shard_ids() if store.shard(sid).kind == "sim"]
    noisy = {s.id: bool(s.attrs["extra"]["config"]["sensor_noise"]) for s in sims}
    sequence = {s.id: str(s.attrs["sequence"]) for s in sims}
    model = load_model(checkpoint)[0].eval() if checkpoint is not None else None
    hw = model.size if model is not None else (135, 240)
    tally = Tally()
    per_frame: dict[str, list[float]] = {}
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
                per_frame[f"{sid}:{f}"] = [
                    float(err[j][thin[j]].sum()),
                    int(thin[j].sum()),
                    float(err[j][valid[j]].sum()),
                    int(valid[j].sum()),
                ]
                tally.add(f"thin, val {render}", err[j], thin[j])
                tally.add(f"entire, val {render}", err[j], valid[j])
                depth = x[j] * max_depth
                for lo, hi, name in BANDS:
                    tally.add(f"thin, val {name}", err[j], thin[j] & (depth >= lo) & (depth < hi))
                twins[(sequence[sid], f, noisy[sid])] = {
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
    return figures, per_frame


def intervals(frames: dict[str, dict[str, list[float]]], reference: str, resamples: int = 2000, block: int = 10) -> str:
    """Validation MSE and ratios with 95 % block-bootstrap intervals: blocks of `block`
    consecutive frames of one shard are drawn with replacement (neighbouring frames are alike,
    so frames one by one would make the intervals too narrow); ratios are paired, every
    method on the same draw."""
    keys = sorted(next(iter(frames.values())))
    blocks: dict[tuple[str, int], list[int]] = defaultdict(list)
    for i, key in enumerate(keys):
        sid, f = key.rsplit(":", 1)
        blocks[(sid, int(f) // block)].append(i)
    groups = list(blocks.values())
    rng = np.random.default_rng(0)
    draws = [np.concatenate([groups[g] for g in rng.integers(0, len(groups), len(groups))]) for _ in range(resamples)]
    table = {name: np.array([f[k] for k in keys], np.float64) for name, f in frames.items()}

    def mse(name: str, col: int, idx: np.ndarray) -> float:
        a = table[name][idx]
        return float(a[:, col].sum() / max(a[:, col + 1].sum(), 1))

    def cell(fn: Callable[[np.ndarray], float]) -> str:
        point = fn(np.arange(len(keys)))
        lo, hi = np.percentile([fn(d) for d in draws], [2.5, 97.5])
        return f"{point:.4g} ({lo:.3g}-{hi:.3g})"

    lines = [
        f"| method | thin MSE | entire MSE | thin / {reference} | entire / {reference} | thin / FFT |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name in table:
        cells = [cell(lambda d, n=name: mse(n, 0, d)), cell(lambda d, n=name: mse(n, 2, d))]
        for col, ref in ((0, reference), (2, reference), (0, "FFT")):
            ok = ref in table and ref != name
            cells.append(cell(lambda d, n=name, c=col, r=ref: mse(n, c, d) / mse(r, c, d)) if ok else "")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


PICTURED = (
    ("thin, val", "all"),
    ("thin, val < 3 m", "< 3 m"),
    ("thin, val 3-6 m", "3-6 m"),
    ("thin, val >= 6 m", ">= 6 m"),
    ("twin thin, noise kept", "noise kept"),
    ("twin thin, noise dropped", "noise dropped"),
)


def save_bars(path: Path, columns: dict[str, dict[str, float]]) -> Path:
    """Thin-pixel MSE per region and method as grouped bars."""
    fig = new_figure(1100, 520)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(len(columns), 1)
    x = np.arange(len(PICTURED))
    from matplotlib import colormaps

    colours = colormaps["tab10" if len(columns) <= 10 else "tab20"].colors  # type: ignore[attr-defined]
    for i, (name, figures) in enumerate(columns.items()):
        offset = (i - (len(columns) - 1) / 2) * width
        values = [figures.get(k, np.nan) for k, _ in PICTURED]
        ax.bar(x + offset, values, width, label=name, color=colours[i % len(colours)])
    ax.set_xticks(x, [label for _, label in PICTURED])
    ax.set_ylabel("thin-pixel MSE (depth in [0, 1])")
    ax.set_xlabel("validation thin pixels: all, by distance; noisy renders against their clean twin")
    ax.legend(fontsize="small")
    ax.grid(axis="y", alpha=0.3)
    return save_figure(path, fig, title="Where thin obstacles are lost", description="experiments/diagnose.py")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--table1", required=True, help="a folder prepared by experiments/table1.py")
    ap.add_argument("checkpoints", nargs="+", help="seVAE / vanilla VAE checkpoints trained on it")
    ap.add_argument("--out", default="")
    ap.add_argument("--labeled-share", type=float, default=1 / 3)
    ap.add_argument("--label-seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--reference", default="vae", help="the run folder that ratios are taken to")
    args = ap.parse_args()
    out = Path(args.out or f"{args.table1}/diagnose")
    out.mkdir(parents=True, exist_ok=True)
    path, labelled = truth_copy(Path(args.table1), out, args.labeled_share, args.label_seed)
    columns: dict[str, dict[str, float]] = {}
    frames: dict[str, dict[str, list[float]]] = {}
    for name, ckpt in [("FFT", None), *((Path(c).parent.name, Path(c)) for c in args.checkpoints)]:
        done = out / f"{name}.json"  # kept: a run again adds checkpoints without redoing these
        if not done.is_file() or (ckpt is not None and done.stat().st_mtime < ckpt.stat().st_mtime):
            figures, per_frame = diagnose(path, labelled, ckpt, args.batch)
            done.write_text(json.dumps({"figures": figures, "frames": per_frame}))
            print(f"{name}: done", flush=True)
        kept = json.loads(done.read_text())
        columns[name], frames[name] = kept["figures"], kept["frames"]
    rows = sorted({k for c in columns.values() for k in c})
    lines = ["| figure | " + " | ".join(columns) + " |", "| --- |" + " --- |" * len(columns)]
    for row in rows:
        cells = [f"{c[row]:.4g}" if row in c and np.isfinite(c[row]) else "" for c in columns.values()]
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    md = "\n".join(lines) + "\n"
    md += "\nValidation, simulated frames, 95 % block-bootstrap intervals:\n\n" + intervals(frames, args.reference)
    (out / "diagnose.md").write_text(md)
    save_bars(out / "diagnose.png", columns)
    (out / "diagnose.json").write_text(json.dumps(columns, indent=1))
    print(md)


if __name__ == "__main__":
    main()
