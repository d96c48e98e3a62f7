"""Shuffled loading throughput: the store Dataset vs the same pipeline over a .npy memmap.

Both produce the same items (normalised depth, valid mask, seVAE weights) for shuffled
frames; the store side uses the shard-aware sampler. Printed for 0 and 2 workers.

Usage: python bench/loader.py [--frames 1024] [--batch 64]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from depthkit.data import StoreDataset, make_loader, make_split
from depthkit.data.normalize import normalize_depth
from depthkit.geometry import Intrinsics
from depthkit.label.weights import thin_weights
from depthkit.store import ShardWriter, Source, create_store
from depthkit.synthetic import synthetic_frames


class NpyDataset(Dataset[dict[str, torch.Tensor]]):
    """The same items from memory-mapped .npy arrays (depth, valid, instances)."""

    def __init__(self, root: Path, thin: list[list[int]]) -> None:
        self.root = root
        self.thin = thin
        self.arrays: dict[str, np.ndarray] | None = None
        self.n = len(thin)

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if self.arrays is None:
            self.arrays = {k: np.load(self.root / f"{k}.npy", mmap_mode="r") for k in ("depth", "valid", "instances")}
        a = self.arrays
        valid = np.array(a["valid"][i])
        depth = normalize_depth(np.array(a["depth"][i]), valid, 0.001, 10.0)
        weight = thin_weights(np.array(a["instances"][i]), self.thin[i])
        return {
            "depth": torch.from_numpy(depth)[None],
            "valid": torch.from_numpy(valid)[None],
            "weight": torch.from_numpy(weight)[None],
        }


def rate(loader: DataLoader) -> float:  # type: ignore[type-arg]
    it = iter(loader)
    next(it)  # start-up (worker spawn) is not throughput
    t = time.perf_counter()
    n = 0
    for batch in it:
        n += len(batch["depth"])
    return n / (time.perf_counter() - t)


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
            intrinsics=Intrinsics.from_fov(480, 270, 87),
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
    print(f"{'workers':>8s} {'store f/s':>10s} {'npy f/s':>10s} {'ratio':>6s}")
    for workers in (0, 2):
        store_loader = make_loader(ds, batch_size=args.batch, workers=workers, seed=0)
        npy_loader = DataLoader(
            npy,
            batch_size=args.batch,
            shuffle=True,
            num_workers=workers,
            multiprocessing_context="forkserver" if workers else None,
            persistent_workers=workers > 0,
        )
        r_store = rate(store_loader)
        r_npy = rate(npy_loader)
        print(f"{workers:8d} {r_store:10.0f} {r_npy:10.0f} {r_store / r_npy:6.2f}")


if __name__ == "__main__":
    main()
