"""Shuffled loading throughput: the store Dataset vs the same pipeline over a .npy memmap.

Both produce the same items (normalised depth, valid mask, seVAE weights) for shuffled
frames; the store side uses the shard-aware sampler. Printed in-process, with 2 loader
threads and with 2 DataLoader worker processes.

Usage: python bench/loader.py [--frames 1024] [--batch 64]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, RandomSampler, get_worker_info

from depthkit.data import StoreDataset, make_loader, make_split
from depthkit.data.dataset import batch_tensor, collate_batch
from depthkit.data.loader import ThreadLoader
from depthkit.data.normalize import normalize_depth
from depthkit.label.weights import FrameWeigher
from depthkit.samples.frames import synthetic_frames
from depthkit.store import ShardWriter, Source, create_store
from depthkit.vehicle.camera import camera_intrinsics


class NpyDataset(Dataset[dict[str, torch.Tensor]]):
    """The same items from memory-mapped .npy arrays (depth, instances), built the same way.

    Frame by frame into the batch's tensors, with the same normalisation and weighting code,
    so the two columns differ only in where the frames come from.
    """

    def __init__(self, root: Path, thin: list[list[int]]) -> None:
        self.root = root
        self.thin = [np.unique(np.asarray(t, dtype=np.int64)) for t in thin]
        self.arrays: dict[str, np.ndarray] | None = None
        self.weigher = FrameWeigher()
        self.n = len(thin)

    def __len__(self) -> int:
        return self.n

    def worker_copy(self) -> NpyDataset:
        other = NpyDataset.__new__(NpyDataset)
        other.__dict__.update(self.__dict__ | {"arrays": None, "weigher": FrameWeigher()})
        return other

    def __getstate__(self) -> dict[str, object]:
        return self.__dict__ | {"arrays": None}

    def gather(self, indices: list[int], generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        if self.arrays is None:
            self.arrays = {k: np.load(self.root / f"{k}.npy", mmap_mode="r") for k in ("depth", "instances")}
        a = self.arrays
        n, (h, w) = len(indices), a["depth"].shape[1:]
        shared = get_worker_info() is not None
        depth = batch_tensor((n, 1, h, w), torch.float32, shared)
        valid = batch_tensor((n, 1, h, w), torch.bool, shared)
        weight = batch_tensor((n, 1, h, w), torch.float32, shared)
        d, v, wt = depth.numpy(), valid.numpy(), weight.numpy()
        for row, i in enumerate(indices):
            units = a["depth"][i]
            np.greater(units, 0, out=v[row, 0])
            normalize_depth(units, v[row, 0], 0.001, 10.0, out=d[row, 0])
            self.weigher(a["instances"][i], self.thin[i], wt[row, 0])
        return {"depth": depth, "valid": valid, "weight": weight}

    def __getitems__(self, indices: list[int]) -> dict[str, torch.Tensor]:
        return self.gather(indices)


def rate(loader: Any) -> float:
    it = iter(loader)
    next(it)  # start-up (worker spawn) is not throughput
    t = time.perf_counter()
    n = 0
    for batch in it:
        n += len(batch["depth"])
    return n / (time.perf_counter() - t)


BACKENDS = ((0, "-"), (2, "thread"), (2, "process"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1024)
    ap.add_argument("--batch", type=int, default=64)
    args = ap.parse_args()
    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="depthkit-loader-"))
    store = create_store(tmp / "s.zarr")
    per_seq = 128
    thin_all: list[list[int]] = []
    arrays: dict[str, list[np.ndarray]] = {"depth": [], "valid": [], "instances": []}
    for s in range(args.frames // per_seq):
        frames = synthetic_frames(per_seq, seed=s)
        with ShardWriter(
            store,
            f"seq{s}",
            source=Source("sim", "bench", f"{s:064x}"),
            sequence=f"seq{s}",
            intrinsics=camera_intrinsics(480, 270),
        ) as w:
            for i, f in enumerate(frames):
                w.append(f.depth_m, timestamp_ns=i, instances=f.instances)
                for k in f.thin_ids:
                    w.add_object(i, k, pixels=int((f.instances == k).sum()), width_m=0.02, thin=True, label="rod")
            w.commit()
        sh = store.shard(f"seq{s}")
        got = sh.read(["depth", "valid", "instances"])
        for k in arrays:
            arrays[k].append(got[k])
        thin_all.extend([list(f.thin_ids) for f in frames])
    for k, parts in arrays.items():
        np.save(tmp / f"{k}.npy", np.concatenate(parts))
    make_split(store, val=0.01)
    ds = StoreDataset(store.path, split=None)
    npy = NpyDataset(tmp, thin_all)
    print(f"{len(ds)} frames 270x480, batch {args.batch}; items: depth, valid, weight")
    print(f"{'workers':>20s} {'store f/s':>10s} {'npy f/s':>10s} {'ratio':>6s}")
    for workers, backend in BACKENDS:
        store_loader = make_loader(
            ds, batch_size=args.batch, workers=workers, seed=0, backend="process" if workers == 0 else backend
        )
        npy_loader: object
        if backend == "thread":
            npy_loader = ThreadLoader(npy, RandomSampler(npy), batch_size=args.batch, workers=workers)
        else:
            npy_loader = DataLoader(
                npy,
                batch_size=args.batch,
                shuffle=True,
                num_workers=workers,
                multiprocessing_context="forkserver" if workers else None,
                persistent_workers=workers > 0,
                prefetch_factor=4 if workers else None,
                collate_fn=collate_batch,
            )
        r_store = rate(store_loader)
        r_npy = rate(npy_loader)
        label = f"{workers} ({backend})" if workers else "0 (in-process)"
        print(f"{label:>20s} {r_store:10.0f} {r_npy:10.0f} {r_store / r_npy:6.2f}")


if __name__ == "__main__":
    main()
