"""Store write speed, compression and shuffled reads against HDF5 gzip and plain .npy.

Prints, from one run on the same realistic frames (smooth surfaces, noise, holes, rods):
  - write frames/s and lossless compression ratio of depth: depthkit store vs h5py
    gzip+shuffle vs np.save;
  - shuffled read frames/s: the store read shard-aware (shards in random order, frames
    shuffled within each shard, decoded one by one as the loader does), by one and by two
    threads, and frame-by-frame at random through zarr, vs a memory-mapped .npy;
  - the candidate codecs the store's default was chosen from: write speed, ratio and
    decode speed (the ceiling of any shard-aware read with that codec);
  - what format 2's CRC32C on every chunk costs: the same writer and block reader with
    format 1's chain (zstd 1 alone) and format 2's (zstd 1 + crc32c), best of 3 each.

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
from typing import Any

import h5py
import numpy as np
import zarr
from zarr.codecs import BloscCodec, Crc32cCodec, ZstdCodec

from depthkit.samples.frames import synthetic_frames
from depthkit.store import ShardWriter, Source, create_store, open_store, quantize_depth
from depthkit.store import writer as writer_module
from depthkit.store.blocks import read_encoded_block, write_block
from depthkit.vehicle.camera import camera_intrinsics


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
        intrinsics=camera_intrinsics(480, 270),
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
    depth_arr = shard.array("depth")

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
        acc += int(np.asarray(depth_arr[int(i)])[0, 0])
    t_rand = (time.perf_counter() - t) * n / m

    print("\nshuffled depth reads                   frames/s   vs .npy mmap")
    print(f"  .npy mmap, random frames             {n / t_mm:8.0f}   1.00x")
    print(f"  store, shard-aware shuffle           {n / t_block:8.0f}   {t_mm / t_block:5.2f}x")
    print(f"  store, shard-aware, 2 threads        {n / t_block2:8.0f}   {t_mm / t_block2:5.2f}x")
    print(f"  store, random single frames (zarr)   {n / t_rand:8.0f}   {t_mm / t_rand:5.2f}x")

    # --- codec candidates -----------------------------------------------------------------
    print("\ncodec candidates for depth (one frame per chunk, 64 per shard)   write f/s   ratio   decode f/s")
    candidates: dict[str, Any] = {
        "zstd 1 + crc32c (default, format 2)": (ZstdCodec(level=1), Crc32cCodec()),
        "zstd 1 (format 1)": ZstdCodec(level=1),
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
    checksum_cost(tmp, depth_m, inst)
    shutil.rmtree(tmp, ignore_errors=True)
    assert acc != -1
    print(f"\n(threads: {os.cpu_count()} cores)")


def _write_shard(store_path: Path, depth_m: np.ndarray, inst: np.ndarray) -> tuple[float, float]:
    """(wall, CPU) seconds to write the frames as one shard; CPU time counts the writer's thread."""
    shutil.rmtree(store_path, ignore_errors=True)
    store = create_store(store_path)
    t, c = time.perf_counter(), time.process_time()
    with ShardWriter(
        store, "b", source=Source("sim", "b", "0" * 64), sequence="b", intrinsics=camera_intrinsics(480, 270)
    ) as w:
        for i in range(len(depth_m)):
            w.append(depth_m[i], timestamp_ns=i, instances=inst[i])
        w.commit()
    return time.perf_counter() - t, time.process_time() - c


def _read_shard(store_path: Path) -> tuple[float, float]:
    """(wall, CPU) seconds to decode every frame of depth, valid and instances, block by block."""
    shard = open_store(store_path).shard("b")
    names = ("depth", "valid", "instances")
    scratch: dict[str, np.ndarray] = {n: np.empty((270, 480), np.bool_ if n == "valid" else np.uint16) for n in names}
    t, c = time.perf_counter(), time.process_time()
    for b in range(shard.n_blocks):
        for name, enc in shard.read_encoded_block(list(names), b).items():
            for j in range(len(enc)):
                enc.decode(j, scratch[name])
    return time.perf_counter() - t, time.process_time() - c


def checksum_cost(tmp: Path, depth_m: np.ndarray, inst: np.ndarray, repeats: int = 5) -> None:
    """Format 1 against format 2 through the same writer and reader, interleaved, best of `repeats`.

    Frames per CPU-second are printed beside wall-clock frames/s: on a shared machine they
    are the steadier measure of what the checksums cost.
    """
    n = len(depth_m)
    chains: dict[str, tuple[Any, Any]] = {
        "format 1: zstd 1": (ZstdCodec(level=1), "auto"),
        "format 2: zstd 1 + crc32c": (writer_module.FRAME_CODEC, writer_module.CHECKSUMMED),
    }
    best = {k: np.full(4, np.inf) for k in chains}  # write wall, write cpu, read wall, read cpu
    saved = writer_module.FRAME_CODEC, writer_module.CHECKSUMMED
    try:
        for _ in range(repeats):
            for label, (frame_codec, other) in chains.items():
                writer_module.FRAME_CODEC, writer_module.CHECKSUMMED = frame_codec, other
                path = tmp / "crc.zarr"
                got = np.array([*_write_shard(path, depth_m, inst), *_read_shard(path)])
                best[label] = np.minimum(best[label], got)
    finally:
        writer_module.FRAME_CODEC, writer_module.CHECKSUMMED = saved
    base = best["format 1: zstd 1"]
    print(f"\nchecksum cost, depth + valid + instances ({n} frames, best of {repeats})")
    print(f"  {'':30s} {'write f/s':>10} {'f/CPU-s':>8} {'read f/s':>9} {'f/CPU-s':>8}   vs format 1 (CPU)")
    for label, b in best.items():
        print(
            f"  {label:30s} {n / b[0]:10.0f} {n / b[1]:8.0f} {n / b[2]:9.0f} {n / b[3]:8.0f}"
            f"   write {base[1] / b[1]:4.2f}x, read {base[3] / b[3]:4.2f}x"
        )


if __name__ == "__main__":
    main()
