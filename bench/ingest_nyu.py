"""NYU ingest speed and peak memory on a generated file in the labeled set's v7.3 layout.

Writes a file of --frames full 480x640 frames (gzip-compressed chunks of one frame, as
MATLAB does) in a child process, so that generating it does not count, then ingests it
into a fresh store and prints frames/s (with and without hashing the file) and the peak
resident memory of the ingesting process.

Usage: python bench/ingest_nyu.py [--frames 200] [--keep DIR]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("DEPTHKIT_QUIET", "1")

from depthkit.ingest.nyu import ingest_nyu
from depthkit.samples.nyu import write_demo_mat
from depthkit.store import open_store
from depthkit.store.ids import file_sha256


def _generate(path: str, n: int) -> None:
    write_demo_mat(path, n_frames=n)


def maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--keep", type=Path, default=None, help="Folder to keep the generated file and store in")
    args = ap.parse_args()
    tmp = args.keep or Path(tempfile.mkdtemp(prefix="depthkit-bench-nyu-"))
    tmp.mkdir(parents=True, exist_ok=True)
    mat = tmp / f"nyu_labeled_{args.frames}.mat"
    if not mat.exists():
        t = time.perf_counter()
        child = mp.get_context("spawn").Process(target=_generate, args=(str(mat), args.frames))
        child.start()
        child.join()
        if child.exitcode != 0:
            raise SystemExit("generating the file failed")
        print(
            f"generated {mat.name}: {args.frames} frames 480x640, {mat.stat().st_size / 1e6:.1f} MB "
            f"in {time.perf_counter() - t:.1f} s"
        )
    store_path = tmp / "store.zarr"
    shutil.rmtree(store_path, ignore_errors=True)
    base = maxrss_mb()
    t = time.perf_counter()
    file_sha256(mat)
    t_hash = time.perf_counter() - t
    t = time.perf_counter()
    result = ingest_nyu(store_path, mat)
    t_ingest = time.perf_counter() - t
    peak = maxrss_mb()
    store = open_store(store_path)
    n = sum(s.n_frames for s in store.shards())
    n_obj = sum(len(s.objects()["frame"]) for s in store.shards())
    assert n == result.frames == args.frames
    print(
        f"ingested {n} frames into {len(result.written)} shards ({store.meta.height}x{store.meta.width}), "
        f"{n_obj} objects"
    )
    print(f"  {n / t_ingest:.1f} frames/s end to end ({t_ingest:.2f} s, of which ~{t_hash:.2f} s hashing the file)")
    print(f"  {n / max(t_ingest - t_hash, 1e-9):.1f} frames/s without the hash")
    print(f"  peak RSS {peak:.0f} MB (after imports {base:.0f} MB, so +{peak - base:.0f} MB for the ingest)")
    if args.keep is None:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
