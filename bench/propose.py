"""Speed of the thin-structure proposer (`depthkit.label.thin_candidates`) on one core.

Renders one world per preset (sparse, medium, dense) at store size, 270x480, and times the
proposer on every frame as rendered and after the simulated stereo noise. Prints frames/s
by the clock and by this process's CPU time (what one core does when others compete for it).
Target: >= 200 frames/s on one core.

Usage: python bench/propose.py [--frames 32] [--rounds 3]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from depthkit.ingest.sim import ingest_sim  # noqa: E402
from depthkit.label import thin_candidates  # noqa: E402
from depthkit.label.score import _truth_ids  # noqa: E402
from depthkit.sim.noise import apply_sensor_noise  # noqa: E402
from depthkit.store import create_store  # noqa: E402


def frames(root: Path, n: int) -> tuple[list[np.ndarray], list[np.ndarray], float, float]:
    """(clean frames, noisy frames, fx, max depth) of one world per preset."""
    store = create_store(root / "bench.zarr")
    for preset in ("sparse", "medium", "dense"):
        ingest_sim(store, preset=preset, worlds=1, frames_per_world=n, seed=11)
    clean: list[np.ndarray] = []
    noisy: list[np.ndarray] = []
    rng = np.random.default_rng(0)
    max_depth = store.meta.max_depth_m
    for shard in store.shards():
        thin = _truth_ids(shard)
        data = shard.read(["depth", "instances"])
        for f, (raw, inst) in enumerate(zip(data["depth"], data["instances"], strict=True)):
            d = raw.astype(np.float32) * np.float32(store.meta.depth_unit_m)
            clean.append(d)
            ids = thin.get(f, np.zeros(0, np.int64)).tolist()
            nd, valid = apply_sensor_noise(d, inst.astype(np.int64), shard.intrinsics.fx, ids, rng, max_depth)
            noisy.append(np.where(valid, nd, 0).astype(np.float32))
        fx = shard.intrinsics.fx
    return clean, noisy, fx, max_depth


def rate(images: list[np.ndarray], fx: float, max_depth: float, rounds: int) -> tuple[float, float]:
    """Median over `rounds` of (frames per wall-clock second, frames per CPU second)."""
    walls, cpus = [], []
    thin_candidates(images[0], fx, max_depth_m=max_depth)
    for _ in range(rounds):
        start, cpu = time.perf_counter(), time.process_time()
        for d in images:
            thin_candidates(d, fx, max_depth_m=max_depth)
        walls.append(len(images) / (time.perf_counter() - start))
        cpus.append(len(images) / max(time.process_time() - cpu, 1e-9))
    return float(np.median(walls)), float(np.median(cpus))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=32, help="frames per preset")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        clean, noisy, fx, max_depth = frames(Path(tmp), args.frames)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    h, w = clean[0].shape
    print(
        f"thin_candidates at {h}x{w}, one core, {len(clean)} frames of 3 presets; frames/s as wall / CPU time "
        f"(target >= 200); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"
    )
    for name, images in (("as rendered", clean), ("sensor noise", noisy)):
        wall, cpu = rate(images, fx, max_depth, args.rounds)
        print(f"{name:>14}: {wall:7.1f} / {cpu:7.1f} frames/s  ({1000 / cpu:.2f} ms per frame)")


if __name__ == "__main__":
    main()
