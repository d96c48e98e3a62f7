"""The paper's Table I on depthkit data: seVAE vs vanilla VAE vs FFT reconstruction MSE.

Renders a dense simulated dataset with thin obstacles and sensor noise, adds the real
RealSense fixture, trains the seVAE and the vanilla VAE for the same budget at 135x240, and
evaluates both with the 64-coefficient FFT on the validation side. A longer job: run it in
the background. The paper's shape is the target: seVAE's thin-obstacle MSE well below
vanilla's and FFT's, with whole-image MSE not far above vanilla's.

The paper's training set carried thin-obstacle labels on about a third of its images (21,000
of 35,000 simulated and 1,000 of 31,000 real frames); the rest trained the seVAE unweighted.
``--labeled-share S`` mirrors that: after the split, thin labels are kept on the first S of
the training-side simulated sequences and withheld (objects/thin cleared) on the others; the
validation side keeps all its labels, so the table is measured the same way.

Usage: python experiments/table1.py [--out experiments/out/table1] [--worlds 10] [--frames 200] [--epochs 10]
       [--labeled-share 1.0] [--models sevae,vae] [--compare CKPT ...]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from depthkit.data import load_split, make_split, split_names, split_table
from depthkit.eval import evaluate_recon
from depthkit.ingest.ros import ingest_many
from depthkit.ingest.sim import ingest_sim
from depthkit.label.rewrite import rewrite_labels
from depthkit.store import Store, create_store
from depthkit.train import SeVAEConfig, train_sevae

FIXTURE = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "realsense"


def withhold_labels(store: Store, train_shards: list[str], share: float) -> list[str]:
    """Clear the thin flags of the training-side sim shards beyond the first `share`; returns them."""
    sim = sorted(sid for sid in train_shards if store.shard(sid).kind == "sim")
    keep = round(share * len(sim))
    withheld = sim[keep:]
    for sid in withheld:
        table = store.shard(sid).objects()
        if np.asarray(table["thin"], dtype=bool).any():
            table["thin"] = np.zeros(len(table["thin"]), dtype=bool)
            rewrite_labels(store, sid, objects=table)
    return withheld


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="experiments/out/table1")
    ap.add_argument("--worlds", type=int, default=10)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=5e-4)
    ap.add_argument("--labeled-share", type=float, default=1.0, help="share of training sim sequences keeping labels")
    ap.add_argument("--models", default="sevae,vae", help="which to train: sevae, vae or both")
    ap.add_argument("--name", default="", help="suffix of the run folders (sevae<name>, vae<name>)")
    ap.add_argument("--compare", nargs="*", default=[], help="more checkpoints to evaluate beside these")
    args = ap.parse_args()
    out = Path(args.out)
    t0 = time.perf_counter()
    store = create_store(out / "store.zarr", exist_ok=True)
    ingest_sim(store, preset="dense", worlds=args.worlds, frames_per_world=args.frames, sensor_noise=True, seed=1)
    if FIXTURE.is_dir():
        ingest_many(store, sorted(FIXTURE.glob("*.bag")), say=print)
    # the split is made once: withholding labels changes the strata a new split would balance
    split = (
        load_split(store, "table1")
        if "table1" in split_names(store)
        else make_split(store, name="table1", val=0.2, seed=0)
    )
    if args.labeled_share < 1.0:
        train = [sid for sid, _ in split.frames(store, "train")]
        withheld = withhold_labels(store, train, args.labeled_share)
        print(f"thin labels withheld on {len(withheld)} training sim sequences: {', '.join(withheld)}")
    for row in split_table(store, split):
        print(f"{row['kind']:10s} train {row['train']:5d} val {row['val']:5d} labeled train {row['train_labeled']}")
    print(f"data ready in {time.perf_counter() - t0:.0f} s")
    checkpoints = []
    chosen = [m.strip() for m in args.models.split(",") if m.strip()]
    for name, vanilla in (("sevae", False), ("vae", True)):
        if name not in chosen:
            continue
        t = time.perf_counter()
        run = out / f"{name}{args.name}"
        cfg = SeVAEConfig(
            store=str(out / "store.zarr"),
            out=str(run),
            split="table1",
            epochs=args.epochs,
            batch=args.batch,
            lr=args.lr,
            size="135x240",
            vanilla=vanilla,
            workers=2,
            resume=(run / "last.pt").exists(),
        )
        result = train_sevae(cfg, say=print)
        checkpoints.append(result.checkpoint)
        print(f"{name}: {args.epochs} epochs in {time.perf_counter() - t:.0f} s")
    checkpoints += [Path(c) for c in args.compare]
    recon = evaluate_recon(
        out / "store.zarr", split="table1", side="val", checkpoints=checkpoints, fft=True, out=out / "recon"
    )
    print(recon.markdown)
    print(f"total {time.perf_counter() - t0:.0f} s; files in {out / 'recon'}")


if __name__ == "__main__":
    main()
