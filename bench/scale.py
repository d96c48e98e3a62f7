"""Beyond one machine: Dask ingest on 1 and 2 workers, and the store in a bucket beside a folder.

Printed side by side in one run:
  (1) ``ingest sim`` of `--worlds` worlds (one Dask task each) on a local cluster of 2
      workers vs 1: frames/s, and their ratio (target >= 1.7x on 2 free cores). The
      clusters are started before the clock starts: the figure is the ingest's, not the
      start-up's (printed apart). Each column is the best of `--repeat` ingests, the
      columns interleaved, so that other load on the machine weighs on all alike.
  (2) the same ingest on 2 workers into moto's S3 server on loopback vs a local folder:
      frames/s and their ratio (informative: loopback has no network latency, so this is
      the client's own cost of writing objects instead of files).
  (3) the training loader (`make_loader`, 2 worker processes, shuffled, shard-aware) over
      the two stores just written: frames/s from the bucket vs the folder (target >= 0.5x),
      best of `--epochs` epochs, each epoch's first batch (the workers' start-up) not counted.

moto's server (`moto.server.ThreadedMotoServer`) runs in a process of its own, so its
request handling does not share an interpreter lock with the client, the ingest tasks or
the loader's workers. A figure that needs the object store prints "unavailable" with the
reason if writing or reading there fails.

Usage: python bench/scale.py [--worlds 8] [--frames-per-world 32] [--preset medium]
                             [--batch 16] [--epochs 3] [--repeat 2]
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing
import os
import shutil
import socket
import tempfile
import time
import urllib.request
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from depthkit.cluster import error_line, failed, local_cluster, run_tasks
from depthkit.ingest.sim import ingest_world, sim_worlds
from depthkit.store import writable_store

REGION = "us-east-1"


def _serve(port: int, stop: Any) -> None:
    """moto's S3 server in a process of its own, until `stop` is set."""
    from moto.server import ThreadedMotoServer

    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # one line per request otherwise
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    stop.wait()
    server.stop()


@contextmanager
def moto_bucket() -> Iterator[tuple[str, dict[str, Any]]]:
    """moto's S3 server on a free loopback port with one bucket: (bucket URL, storage options)."""
    import boto3

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = int(sock.getsockname()[1])
    ctx = multiprocessing.get_context("spawn")
    stop = ctx.Event()
    proc = ctx.Process(target=_serve, args=(port, stop), daemon=True)
    proc.start()
    endpoint = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                urllib.request.urlopen(f"{endpoint}/moto-api/", timeout=1).close()
                break
            except OSError:
                if time.monotonic() > deadline or not proc.is_alive():
                    raise RuntimeError(f"moto's server did not start on {endpoint}") from None
                time.sleep(0.2)
        bucket = f"scale-{uuid.uuid4().hex[:8]}"
        boto3.client(
            "s3",
            endpoint_url=endpoint,
            aws_access_key_id="testing",
            aws_secret_access_key="testing",
            region_name=REGION,
        ).create_bucket(Bucket=bucket)
        options = {
            "endpoint_url": endpoint,
            "key": "testing",
            "secret": "testing",
            "client_kwargs": {"region_name": REGION},
        }
        yield f"s3://{bucket}", options
    finally:
        stop.set()
        proc.join(10)


def ingest_rate(
    store: str, scheduler: str, args: argparse.Namespace, storage_options: dict[str, Any] | None = None
) -> float:
    """Frames/s of one ``ingest sim`` on the cluster at `scheduler`; raises if a world failed."""
    target = writable_store(store, storage_options=storage_options)
    tasks = sim_worlds(
        target, args.preset, args.worlds, args.frames_per_world, args.seed, storage_options=storage_options
    )
    t = time.perf_counter()
    outcomes = run_tasks(ingest_world, tasks, scheduler=scheduler, label=lambda w: w.name, progress=False)
    elapsed = time.perf_counter() - t
    bad = failed(outcomes)
    if bad:
        raise RuntimeError(f"{bad[0].label}: {bad[0].error}")
    return sum(o.summary["frames"] for o in outcomes if o.summary) / elapsed


def loader_rate(store: str, batch: int, epoch: int, storage_options: dict[str, Any] | None = None) -> float:
    """Frames/s of one shuffled epoch through `make_loader` with 2 worker processes (its
    first batch, the workers' start-up, not counted)."""
    from depthkit.data import StoreDataset, make_loader

    ds = StoreDataset(store, split=None, storage_options=storage_options)
    it = iter(make_loader(ds, batch_size=batch, workers=2, seed=0, epoch=epoch))
    next(it)
    t, n = time.perf_counter(), 0
    for b in it:
        n += len(b["depth"])
    if n == 0:
        raise RuntimeError(f"one batch of {batch} holds every frame: nothing left to time (lower --batch)")
    return n / (time.perf_counter() - t)


def row(name: str, a: float | str, b: float | str, ratio: str) -> None:
    def cell(v: float | str) -> str:
        return f"{v:12.1f}" if isinstance(v, float) else f"{v:>12s}"

    print(f"{name:<34s}{cell(a)}{cell(b)}  {ratio}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--worlds", type=int, default=8)
    ap.add_argument("--frames-per-world", type=int, default=32)
    ap.add_argument("--preset", default="medium")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=2, help="best of this many ingests per column, interleaved")
    args = ap.parse_args()
    os.environ.setdefault("DEPTHKIT_QUIET", "1")
    tmp = Path(tempfile.mkdtemp(prefix="depthkit-scale-"))
    frames = args.worlds * args.frames_per_world
    print(f"ingest sim: {args.worlds} worlds x {args.frames_per_world} frames ({args.preset}), {os.cpu_count()} CPUs")
    best: dict[str, float] = {}
    s3_error = ""

    def keep(key: str, value: float) -> None:
        best[key] = max(best.get(key, 0.0), value)

    try:
        t = time.perf_counter()
        with local_cluster(1) as one, local_cluster(2) as two, moto_bucket() as (bucket, options):
            print(f"  clusters of 1 and 2 workers and the S3 server started in {time.perf_counter() - t:.1f} s")
            local, s3_store = str(tmp / "w2-0.zarr"), f"{bucket}/sim-0.zarr"
            for r in range(args.repeat):
                keep("local1", ingest_rate(str(tmp / f"w1-{r}.zarr"), one.scheduler_address, args))
                keep("local2", ingest_rate(str(tmp / f"w2-{r}.zarr"), two.scheduler_address, args))
                if not s3_error:
                    try:
                        keep("s3", ingest_rate(f"{bucket}/sim-{r}.zarr", two.scheduler_address, args, options))
                    except Exception as exc:  # the figure is reported unavailable, with why
                        s3_error = error_line(exc)
            for epoch in range(args.epochs):  # interleaved, best epoch of each
                keep("load_local", loader_rate(local, args.batch, epoch))
                if not s3_error:
                    try:
                        keep("load_s3", loader_rate(s3_store, args.batch, epoch, options))
                    except Exception as exc:
                        s3_error = error_line(exc)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"\n{'':<34s}{'frames/s':>12s}{'frames/s':>12s}  ratio")
    w1, w2 = best["local1"], best["local2"]
    row("(1) ingest: 2 workers | 1 worker", w2, w1, f"{w2 / w1:.2f}x (target >= 1.7x)")
    if "s3" in best:
        row("(2) ingest, 2 workers: s3 | local", best["s3"], w2, f"{best['s3'] / w2:.2f}x (informative)")
    else:
        row("(2) ingest, 2 workers: s3 | local", "unavailable", w2, s3_error)
    if "load_s3" in best:
        ratio = best["load_s3"] / best["load_local"]
        row("(3) loader, 2 workers: s3 | local", best["load_s3"], best["load_local"], f"{ratio:.2f}x (target >= 0.5x)")
    else:
        row("(3) loader, 2 workers: s3 | local", "unavailable", best.get("load_local", "-"), s3_error)
    print(
        f"({frames} frames per ingest, best of {args.repeat}; loader batch {args.batch}, "
        f"best of {args.epochs} shuffled epochs)"
    )


if __name__ == "__main__":
    main()
