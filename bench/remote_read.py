"""Reading depth shards from S3: zarr's FsspecStore over s3fs vs its ObjectStore over obstore.

Writes a depth array laid out as depthkit shards are (uint16 frames of 270x480, one
chunk a frame, 64 frames to a zarr shard, zstd 1 + CRC32C inside, index CRC32C) into moto's
S3 server on loopback, then times reading every frame back with each store as the loader
does: one GET per zarr shard (`read_encoded_block`), each frame checked and decoded, by one
thread and by four. Also times zarr's own slicing (``arr[a:b]``), which reads the shard
index first and then ranges. Best of `--repeat` runs, the backends interleaved; frames/s, higher is better.

moto runs in a separate process, so its request handling does not share the client's
interpreter lock. Loopback has no network latency: the figures compare the clients' own
costs, the part that differs between them; a real endpoint adds the same latency to both.

Usage: python bench/remote_read.py [--frames 512] [--repeat 3]
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import zarr

from depthkit.store import FRAME_CODEC
from depthkit.store import format as fmt
from depthkit.store.blocks import read_encoded_block, write_block
from depthkit.store.location import Backend, parse_location, zarr_store

BUCKET = "bench"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_moto() -> tuple[subprocess.Popen[bytes], str]:
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    endpoint = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while True:
        try:
            urllib.request.urlopen(f"{endpoint}/moto-api/", timeout=1).close()
            break
        except OSError:
            if time.monotonic() > deadline or proc.poll() is not None:
                proc.kill()
                raise SystemExit("moto's server did not start") from None
            time.sleep(0.2)
    import boto3

    boto3.client(
        "s3", endpoint_url=endpoint, aws_access_key_id="x", aws_secret_access_key="x", region_name="us-east-1"
    ).create_bucket(Bucket=BUCKET)
    return proc, endpoint


def depth_frames(n: int, h: int, w: int, seed: int = 0) -> np.ndarray:
    """Stereo-like depth in mm: a tilted wall, a floor, boxes, disparity-quantised noise, holes."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    out = np.empty((n, h, w), np.uint16)
    for i in range(n):
        z = 6.0 - 2.0 * (u / w) + 0.3 * np.sin(0.05 * i)
        floor = v > 0.6 * h
        z = np.where(floor, 1.2 * h / np.maximum(v - 0.45 * h, 1.0) * 0.4, z)
        for k in range(3):
            x0 = int((0.2 + 0.25 * k) * w + 10 * np.sin(0.03 * i + k))
            z[h // 4 : h // 2, x0 : x0 + w // 10] = 2.0 + k
        disparity = np.round(380.0 / z * 8) / 8  # sub-pixel steps, as stereo matchers give
        z = 380.0 / np.maximum(disparity, 1e-3) + rng.normal(0, 0.002, z.shape)
        mm = np.clip(z * 1000, 0, 10000).astype(np.uint16)
        mm[rng.random((h, w)) < 0.03] = 0
        out[i] = mm
    return out


def write_array(store: Any, frames: np.ndarray) -> None:
    n, h, w = frames.shape
    arr = zarr.create_array(
        store,
        name="shards/bench/depth",
        shape=(n, h, w),
        chunks=(1, h, w),
        shards=(fmt.FRAMES_PER_SHARD, h, w),
        dtype="uint16",
        compressors=FRAME_CODEC,
        fill_value=0,
        overwrite=True,
    )
    for b in range(0, n, fmt.FRAMES_PER_SHARD):
        write_block(arr, b // fmt.FRAMES_PER_SHARD, frames[b : b + fmt.FRAMES_PER_SHARD])


def _rate(fn: Callable[[], int]) -> float:
    t0 = time.perf_counter()
    n = fn()
    return n / (time.perf_counter() - t0)


def readers(url: str, options: dict[str, Any], backend: Backend, frames: np.ndarray) -> dict[str, Callable[[], int]]:
    """The timed reads over one backend's store, after checking it reads back what was written."""
    store = zarr_store(parse_location(url, options), read_only=True, backend=backend)
    arr = zarr.open_array(store, path="shards/bench/depth", mode="r")
    n_blocks = -(-arr.shape[0] // fmt.FRAMES_PER_SHARD)
    sample = read_encoded_block(arr, 0).decode_all()
    assert np.array_equal(sample, frames[: len(sample)]), f"{backend}: frames differ from those written"

    def blocks(threads: int) -> Callable[[], int]:
        def run() -> int:
            def one(b: int) -> int:
                block = read_encoded_block(arr, b)
                out = np.empty(block.frame_shape, block.dtype)
                for j in range(len(block)):
                    block.decode(j, out)
                return len(block)

            if threads == 1:
                return sum(one(b) for b in range(n_blocks))
            with ThreadPoolExecutor(threads) as pool:
                return sum(pool.map(one, range(n_blocks)))

        return run

    def zarr_slices() -> int:
        total = 0
        for b in range(n_blocks):
            total += len(np.asarray(arr[b * fmt.FRAMES_PER_SHARD : (b + 1) * fmt.FRAMES_PER_SHARD]))
        return total

    return {"blocks, 1 thread": blocks(1), "blocks, 4 threads": blocks(4), "zarr slices": zarr_slices}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=512)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    proc, endpoint = start_moto()
    try:
        options = {"endpoint_url": endpoint, "key": "x", "secret": "x", "client_kwargs": {"region_name": "us-east-1"}}
        url = f"s3://{BUCKET}/remote-read.zarr"
        frames = depth_frames(args.frames, fmt.DEFAULT_HEIGHT, fmt.DEFAULT_WIDTH)
        write_array(zarr_store(parse_location(url, options), backend="fsspec"), frames)
        print(f"{args.frames} depth frames {fmt.DEFAULT_HEIGHT}x{fmt.DEFAULT_WIDTH}, moto on {endpoint}; frames/s")
        backends: tuple[Backend, ...] = ("fsspec", "obstore")
        runs = {b: readers(url, options, b, frames) for b in backends}
        cols = list(runs["fsspec"])
        results = {b: dict.fromkeys(cols, 0.0) for b in backends}
        for _ in range(args.repeat):  # interleaved, so a busy moment of the machine hits both alike
            for col in cols:
                for b in backends:
                    results[b][col] = max(results[b][col], _rate(runs[b][col]))
        print(f"{'store':<28}" + "".join(f"{c:>20}" for c in cols))
        for backend, row in results.items():
            name = "FsspecStore (s3fs)" if backend == "fsspec" else "ObjectStore (obstore)"
            print(f"{name:<28}" + "".join(f"{row[c]:>20.0f}" for c in cols))
    finally:
        proc.terminate()
        proc.wait(timeout=10)


if __name__ == "__main__":
    main()
