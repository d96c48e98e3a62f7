"""Store write speed, compression and shuffled reads against HDF5 gzip and plain .npy.

Prints, from one run on the same realistic frames (smooth surfaces, noise, holes, rods):
  - write frames/s and lossless compression ratio of depth: depthkit store vs h5py
    gzip+shuffle vs np.save;
  - shuffled read frames/s: the store read shard-aware (shards in random order, frames
    shuffled within each shard, decoded one by one as the loader does), by one and by two
    threads, and frame-by-frame at random through zarr, vs a memory-mapped .npy;
  - the candidate codecs the store's default was chosen from: write speed, ratio and
    decode speed (the ceiling of any shard-aware read with that codec).

Usage: python bench/store.py [--frames 512]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import h5py
import numpy as np
import zarr
from zarr.codecs import BloscCodec, ZstdCodec

from depthkit.geometry import Intrinsics
from depthkit.store import ShardWriter, Source, create_store, open_store, quantize_depth
from depthkit.store.blocks import read_encoded_block, write_block
from depthkit.synthetic import synthetic_frames


def du(path: Path) -> int:
    return path.stat().st_size if path.is_file() else sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=512)
    args = ap.parse_args()
    n = args.frames
    tmp = Path(tempfile.mkdtemp(prefix="depthkit-bench-"))
    frames = synthetic_frames(n, seed=7)
    depth_m = np.stack([f.depth_m for f in frames])
    inst = np.stack([f.instances for f in frames])
    depth, valid = quantize_depth(depth_m, 0.001, 10.0)
    raw_depth = depth.nbytes
    print(f"{n} frames 270x480, {raw_depth / 1e6:.1f} MB of uint16 depth, {(~valid).mean() * 100:.1f}% invalid pixels")

    # --- writes (depth + valid + instances in every format) ---------------------------
    store = create_store(tmp / "s.zarr")
    t = time.perf_counter()
    with ShardWriter(
        store,
        "bench",
        source=Source("sim", "bench", "0" * 64),
        sequence="bench",
        intrinsics=Intrinsics.from_fov(480, 270, 87),
    ) as w:
        for i in range(n):
            w.append(depth_m[i], timestamp_ns=i, instances=inst[i])
        w.commit()
    t_store = time.perf_counter() - t
    depth_bytes = du(tmp / "s.zarr" / "shards" / "bench" / "depth")

    t = time.perf_counter()
    with h5py.File(tmp / "gzip.h5", "w") as f:
        for name, arr in (("depth", depth), ("valid", valid), ("instances", inst)):
            f.create_dataset(name, data=arr, chunks=(1, 270, 480), compression="gzip", shuffle=True)
    t_h5 = time.perf_counter() - t
    with h5py.File(tmp / "gzip.h5") as f:
        h5_depth = f["depth"].id.get_storage_size()

    t = time.perf_counter()
    for name, arr in (("depth", depth), ("valid", valid), ("instances", inst)):
        np.save(tmp / f"{name}.npy", arr)
    t_npy = time.perf_counter() - t

    print("\nwrite (depth + valid + instances)      frames/s   depth ratio   vs h5py gzip")
    print(
        f"  depthkit store (zstd 1)              {n / t_store:8.0f}   {raw_depth / depth_bytes:8.2f}x   "
        f"{t_h5 / t_store:6.2f}x faster"
    )
    print(f"  h5py gzip+shuffle                    {n / t_h5:8.0f}   {raw_depth / h5_depth:8.2f}x   1.00x")
    print(f"  np.save                              {n / t_npy:8.0f}   {1.0:8.2f}x   {t_h5 / t_npy:6.2f}x faster")

    # --- shuffled reads -----------------------------------------------------------------
    rng = np.random.default_rng(0)
    mm = np.load(tmp / "depth.npy", mmap_mode="r")
    order = rng.permutation(n)
    t = time.perf_counter()
    acc = 0
    for i in order:
        acc += int(np.array(mm[i])[0, 0])
    t_mm = time.perf_counter() - t

    ro = open_store(tmp / "s.zarr")
    shard = ro.shard("bench")
    arr = shard.array("depth")

    def shard_aware(blocks: list[int], seed: int) -> int:
        """Blocks in the given order, frames shuffled within each, decoded one by one."""
        r = np.random.default_rng(seed)
        scratch = np.empty(depth.shape[1:], np.uint16)
        total = 0
        for b in blocks:
            enc = shard.read_encoded_block(["depth"], b)["depth"]
            for j in r.permutation(len(enc)):
                total += int(enc.decode(int(j), scratch)[0, 0])
        return total

    blocks = [int(b) for b in rng.permutation(shard.n_blocks)]
    t = time.perf_counter()
    acc += shard_aware(blocks, 1)
    t_block = time.perf_counter() - t
    t = time.perf_counter()
    with ThreadPoolExecutor(2) as pool:  # two readers, each owning half of the blocks
        acc += sum(pool.map(shard_aware, [blocks[0::2], blocks[1::2]], [2, 3]))
    t_block2 = time.perf_counter() - t

    m = min(n, 128)
    t = time.perf_counter()
    for i in order[:m]:
        acc += int(np.asarray(arr[int(i)])[0, 0])
    t_rand = (time.perf_counter() - t) * n / m

    print("\nshuffled depth reads                   frames/s   vs .npy mmap")
    print(f"  .npy mmap, random frames             {n / t_mm:8.0f}   1.00x")
    print(f"  store, shard-aware shuffle           {n / t_block:8.0f}   {t_mm / t_block:5.2f}x")
    print(f"  store, shard-aware, 2 threads        {n / t_block2:8.0f}   {t_mm / t_block2:5.2f}x")
    print(f"  store, random single frames (zarr)   {n / t_rand:8.0f}   {t_mm / t_rand:5.2f}x")

    # --- codec candidates -----------------------------------------------------------------
    print("\ncodec candidates for depth (one frame per chunk, 64 per shard)   write f/s   ratio   decode f/s")
    candidates = {
        "zstd 1 (default)": ZstdCodec(level=1),
        "zstd 3": ZstdCodec(level=3),
        "blosc lz4 bitshuffle": BloscCodec(cname="lz4", clevel=5, shuffle="bitshuffle"),
        "blosc zstd1 bitshuffle": BloscCodec(cname="zstd", clevel=1, shuffle="bitshuffle"),
        "blosc zstd3 noshuffle": BloscCodec(cname="zstd", clevel=3, shuffle="noshuffle"),
        "blosc lz4 noshuffle": BloscCodec(cname="lz4", clevel=5, shuffle="noshuffle"),
        "blosc lz4hc 7 noshuffle": BloscCodec(cname="lz4hc", clevel=7, shuffle="noshuffle"),
    }
    for name, codec in candidates.items():
        p = tmp / f"codec-{abs(hash(name))}.zarr"
        t = time.perf_counter()
        a = zarr.create_array(
            str(p),
            shape=depth.shape,
            chunks=(1, 270, 480),
            shards=(64, 270, 480),
            dtype="uint16",
            compressors=codec,
            fill_value=0,
        )
        for s in range(0, n, 64):
            write_block(a, s // 64, depth[s : s + 64])
        dt = time.perf_counter() - t
        scratch = np.empty(depth.shape[1:], np.uint16)
        t = time.perf_counter()
        for s in range(0, n, 64):
            enc = read_encoded_block(a, s // 64)
            for j in range(len(enc)):
                enc.decode(j, scratch)
        dt_read = time.perf_counter() - t
        print(f"  {name:62s} {n / dt:8.0f}   {raw_depth / du(p):5.2f}x   {n / dt_read:8.0f}")
    shutil.rmtree(tmp, ignore_errors=True)
    assert acc != -1
    print(f"\n(threads: {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
