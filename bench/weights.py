"""Speed of the seVAE loss weights (`depthkit.label.thin_weights`) on one core.

Frames are 270x480 instance maps with 1 to 50 instances (rods and boxes of random size,
half of them thin). Prints frames/s, by the clock and by this process's CPU time (the
second is what one core does when others compete for it), for one image per call and for batches of 64 (the
loaders' block size), with a new output array per call and with one reused (``out=``).
Target: >= 2,000 frames/s on one core.

Usage: python bench/weights.py [--seconds 1.0]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from depthkit.label import thin_weights  # noqa: E402

H, W = 270, 480


def instance_maps(n_frames: int, n_instances: int, rng: np.random.Generator) -> tuple[np.ndarray, list[list[int]]]:
    maps = np.zeros((n_frames, H, W), np.uint16)
    thin: list[list[int]] = []
    for b in range(n_frames):
        ids = rng.choice(np.arange(1, 65536), n_instances, replace=False)
        for k, i in enumerate(ids):
            if k % 2 == 0:  # a rod
                x, wd = int(rng.integers(0, W - 6)), int(rng.integers(1, 6))
                maps[b, :, x : x + wd] = i
            else:  # a box
                y, x = int(rng.integers(0, H - 40)), int(rng.integers(0, W - 60))
                maps[b, y : y + int(rng.integers(5, 40)), x : x + int(rng.integers(5, 60))] = i
        thin.append([int(i) for i in ids[::2]])
    return maps, thin


def rate(fn: object, frames_per_call: int, seconds: float) -> tuple[float, float]:
    """(frames per wall-clock second, frames per second of this process's CPU time)."""
    assert callable(fn)
    fn()
    n, start, cpu = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - start < seconds:
        fn()
        n += 1
    return n * frames_per_call / (time.perf_counter() - start), n * frames_per_call / (time.process_time() - cpu)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=1.0)
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    rng = np.random.default_rng(0)
    print(
        f"thin_weights at {H}x{W}, one core; frames/s as wall / CPU time (target >= 2000); "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"
    )
    print(f"{'instances':>10} {'1 image/call':>16} {'64 images/call':>16} {'64, out= reused':>16}")
    for n_inst in (1, 5, 10, 25, 50):
        maps, thin = instance_maps(64, n_inst, rng)
        single = rate(lambda m=maps, t=thin: thin_weights(m[0], t[0]), 1, args.seconds)
        batch = rate(lambda m=maps, t=thin: thin_weights(m, t), 64, args.seconds)
        buf = np.empty(maps.shape, np.float32)
        reused = rate(lambda m=maps, t=thin, o=buf: thin_weights(m, t, out=o), 64, args.seconds)
        cells = " ".join(f"{f'{a:,.0f} / {b:,.0f}':>16}" for a, b in (single, batch, reused))
        print(f"{n_inst:>10d} {cells}")


if __name__ == "__main__":
    main()
