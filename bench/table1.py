"""The paper's Table I on depthkit data: seVAE vs vanilla VAE vs FFT reconstruction MSE.

Renders a dense simulated dataset with thin obstacles and sensor noise, adds the real
RealSense fixture, trains the seVAE and the vanilla VAE for the same budget at 135x240, and
evaluates both with the 64-coefficient FFT on the validation side. A longer job: run it in
the background. The paper's shape is the target: seVAE's thin-obstacle MSE well below
vanilla's and FFT's, with whole-image MSE not far above vanilla's.

Usage: python bench/table1.py [--out bench/out/table1] [--worlds 10] [--frames 200] [--epochs 10]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from depthkit.data import make_split, split_table
from depthkit.eval import evaluate_recon
from depthkit.ingest.ros import ingest_many
from depthkit.ingest.sim import ingest_sim
from depthkit.store import create_store
from depthkit.train import SeVAEConfig, train_sevae

FIXTURE = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "realsense"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="bench/out/table1")
    ap.add_argument("--worlds", type=int, default=10)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=5e-4)
    args = ap.parse_args()
    out = Path(args.out)
    t0 = time.perf_counter()
    store = create_store(out / "store.zarr", exist_ok=True)
    ingest_sim(store, preset="dense", worlds=args.worlds, frames_per_world=args.frames, sensor_noise=True, seed=1)
    if FIXTURE.is_dir():
        ingest_many(store, sorted(FIXTURE.glob("*.bag")), say=print)
    split = make_split(store, name="table1", val=0.2, seed=0)
    for row in split_table(store, split):
        print(f"{row['kind']:10s} train {row['train']:5d} val {row['val']:5d} labeled train {row['train_labeled']}")
    print(f"data ready in {time.perf_counter() - t0:.0f} s")
    checkpoints = []
    for name, vanilla in (("sevae", False), ("vae", True)):
        t = time.perf_counter()
        run = out / name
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
    recon = evaluate_recon(
        out / "store.zarr", split="table1", side="val", checkpoints=checkpoints, fft=True, out=out / "recon"
    )
    print(recon.markdown)
    print(f"total {time.perf_counter() - t0:.0f} s; files in {out / 'recon'}")


if __name__ == "__main__":
    main()
