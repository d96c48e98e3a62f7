"""``depthkit check --deep`` against reading every frame through the training loader.

Prints, from one run on the same store (realistic frames with instance maps and their
objects rows, 270x480): frames/s of

  - the loader (`StoreDataset` + `make_loader`, thread backend, ordered) reading every
    frame once, with 1 and 2 workers;
  - ``check_store(deep=True)``, which fetches, checksums and decodes depth, valid and
    instances of every frame and checks depth/valid agreement and the objects rows, with
    1 and 2 threads;

and the ratio (the target is ``--deep`` at 0.5x the loader or better); and what the
format-3 digests cost:

  - ``check_store(deep=False)``, which verifies every block's digest from the shard indexes
    without decoding, against the loader;
  - at commit: `shard_digests` over the committed shard (what `ShardWriter.commit` computes)
    as a share of writing the shard.

Best of 3 each.

Usage: python bench/check.py [--frames 512]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import zarr

from depthkit.data import StoreDataset, make_loader
from depthkit.samples.frames import synthetic_frames
from depthkit.store import ShardWriter, Source, create_store, open_store
from depthkit.store.check import check_store
from depthkit.store.digests import shard_digests
from depthkit.vehicle.camera import camera_intrinsics


def build(path: Path, n: int) -> float:
    """Write the store's one shard; the seconds it took."""
    t = time.perf_counter()
    store = create_store(path)
    frames = synthetic_frames(n, seed=3)
    with ShardWriter(
        store,
        "bench",
        source=Source("sim", "bench", "0" * 64),
        sequence="bench",
        intrinsics=camera_intrinsics(480, 270),
    ) as w:
        for k, f in enumerate(frames):
            j = w.append(f.depth_m, timestamp_ns=k, instances=f.instances)
            ids, counts = np.unique(f.instances, return_counts=True)
            for i, c in zip(ids.tolist(), counts.tolist(), strict=True):
                if i:
                    w.add_object(j, i, pixels=c, width_m=0.03, thin=i % 2 == 1, label="rod")
        w.commit()
    return time.perf_counter() - t


def loader_seconds(path: Path, workers: int) -> float:
    ds = StoreDataset(path, split=None)
    loader = make_loader(ds, batch_size=64, workers=workers, backend="thread", shuffle=False)
    t = time.perf_counter()
    seen = sum(len(batch["index"]) for batch in loader)
    assert seen == len(ds)
    return time.perf_counter() - t


def check_seconds(path: Path, workers: int, deep: bool = True) -> float:
    t = time.perf_counter()
    report = check_store(path, deep=deep, workers=workers)
    assert report.ok, report.table()
    return time.perf_counter() - t


def digests_seconds(path: Path) -> float:
    """The digests of every array of the shard, computed again as its commit did."""
    store = open_store(path)
    (shard_id,) = store.shard_ids()
    group = zarr.open_group(path / "shards" / shard_id, mode="r")
    t = time.perf_counter()
    digests = shard_digests(group, "shards", shard_id)
    elapsed = time.perf_counter() - t
    assert digests == store.shard(shard_id).digests
    return elapsed


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    n = args.frames
    tmp = Path(tempfile.mkdtemp(prefix="depthkit-bench-check-"))
    path = tmp / "s.zarr"
    write = build(path, n)
    best: dict[str, float] = {}
    runs = (
        ("loader", loader_seconds),
        ("check --deep", check_seconds),
        ("check (digests)", lambda p, w: check_seconds(p, w, deep=False)),
    )
    for _ in range(args.repeats):  # interleaved, so load changes hit every run alike
        for workers in (1, 2):
            for label, run in runs:
                key = f"{label}, {workers} worker(s)"
                best[key] = min(best.get(key, np.inf), run(path, workers))
        best["digests"] = min(best.get("digests", np.inf), digests_seconds(path))
    print(f"{n} frames 270x480 (depth, valid, instances, objects rows), best of {args.repeats}")
    print(f"  {'':34s} {'frames/s':>9}   vs loader")
    for workers in (1, 2):
        base = best[f"loader, {workers} worker(s)"]
        for label, _ in runs:
            t = best[f"{label}, {workers} worker(s)"]
            print(f"  {label + f', {workers} worker(s)':34s} {n / t:9.0f}   {base / t:5.2f}x")
    share = best["digests"] / write
    print(f"  digests at commit: {best['digests']:.3f} s of a {write:.2f} s write ({100 * share:.1f} %)")
    print(f"(threads: {os.cpu_count()} cores)")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
