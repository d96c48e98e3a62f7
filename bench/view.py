"""Writing a Rerun view vs reading the same frames through the training loader.

A store of `--frames` synthetic 270x480 frames (depth, instances with thin rods, colour on
half of the shards) is built here. Baseline: one pass of `make_loader` over it in the
calling process (depth normalised, valid, seVAE weights; no workers). View: `view_store`,
which reads the same frames and writes depth, colour, valid, instances and the weight heat
map into an `.rrd` file. Both on the same store in the same run; best of `--repeat`, wall
clock and CPU time of the process (all its threads: Rerun compresses and writes in its own).

Usage: python bench/view.py [--frames 1024] [--repeat 2]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from depthkit.data import StoreDataset, make_loader
from depthkit.samples.frames import synthetic_frames
from depthkit.store import ShardWriter, Source, create_store
from depthkit.vehicle.camera import camera_intrinsics
from depthkit.view import view_store

PER_SHARD = 128


def build(path: Path, frames: int) -> None:
    store = create_store(path)
    for s in range(-(-frames // PER_SHARD)):
        n = min(PER_SHARD, frames - s * PER_SHARD)
        color = s % 2 == 1
        with ShardWriter(
            store,
            f"seq{s}",
            source=Source("realsense" if color else "sim", "bench", f"{s:064x}"),
            sequence=f"seq{s}",
            intrinsics=camera_intrinsics(480, 270),
            with_color=color,
        ) as w:
            for i, f in enumerate(synthetic_frames(n, seed=s)):
                rgb = None
                if color:
                    shade = (np.clip(1 - f.depth_m / 10, 0, 1) * 255).astype(np.uint8)
                    rgb = np.stack([shade, shade // 2, 255 - shade], axis=-1)
                w.append(f.depth_m, timestamp_ns=i * 33_333_333, instances=f.instances, color=rgb)
                for k in f.thin_ids:
                    w.add_object(i, k, pixels=int((f.instances == k).sum()), width_m=0.02, thin=True, label="rod")
            w.commit()


def read_loader(path: Path) -> tuple[float, float, int]:
    t, c = time.perf_counter(), time.process_time()
    ds = StoreDataset(str(path), split=None)
    n = 0
    for batch in make_loader(ds, batch_size=64, workers=0, shuffle=False):
        n += len(batch["depth"])
    return time.perf_counter() - t, time.process_time() - c, n


def write_view(path: Path, out: Path) -> tuple[float, float, int, int]:
    t, c = time.perf_counter(), time.process_time()
    summary = view_store(path, out)
    return time.perf_counter() - t, time.process_time() - c, summary.n_frames, os.path.getsize(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1024)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="depthkit-view-") as folder:
        run(Path(folder), args.frames, args.repeat)


def run(tmp: Path, frames: int, repeat: int) -> None:
    build(tmp / "s.zarr", frames)
    loads, views, load_cpu, view_cpu = [], [], [], []
    size = 0
    for _ in range(repeat):
        t_load, c_load, n_load = read_loader(tmp / "s.zarr")
        t_view, c_view, n_view, size = write_view(tmp / "s.zarr", tmp / "view.rrd")
        assert n_load == n_view == frames
        loads.append(t_load)
        views.append(t_view)
        load_cpu.append(c_load)
        view_cpu.append(c_view)
    load, view = min(loads), min(views)
    cl, cv = min(load_cpu), min(view_cpu)
    print(f"{frames} frames 270x480 (half with colour), best of {repeat}; load average {os.getloadavg()[0]:.1f}")
    print(f"{'':>34s} {'wall s':>7s} {'frames/s':>9s} {'CPU s':>7s}")
    print(f"{'read through the loader (baseline)':>34s} {load:7.2f} {frames / load:9.0f} {cl:7.2f}")
    print(f"{'write the .rrd view':>34s} {view:7.2f} {frames / view:9.0f} {cv:7.2f}")
    print(f"view / loader: {view / load:.2f}x wall, {cv / cl:.2f}x CPU (target <= 2x); .rrd {size / 1e6:.0f} MB")


if __name__ == "__main__":
    main()
