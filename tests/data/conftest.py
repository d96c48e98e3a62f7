from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from depthkit.geometry import Intrinsics
from depthkit.store import ShardWriter, Source, create_store


def add_sequence(store, name: str, n: int, kind: str = "sim", rods: bool = True, seed: int = 0) -> str:
    """A shard whose frame f has depth (f+1) cm everywhere and a 2x30 rod of id 1 (thin)."""
    h, w = store.meta.height, store.meta.width
    rng = np.random.default_rng(seed)
    with ShardWriter(
        store,
        name,
        source=Source(kind, f"test://{name}", f"{abs(hash(name)) % 16**8:064x}"),
        sequence=name,
        intrinsics=Intrinsics(50, 50, w / 2, h / 2),
    ) as wr:
        for f in range(n):
            depth = np.full((h, w), 0.5 + 0.01 * f, np.float32)
            depth[:, : w // 4] = rng.uniform(1, 3, (h, w // 4))  # asymmetric: flips show
            depth[0, 0] = 0.0
            inst = np.zeros((h, w), np.uint16)
            if rods:
                inst[2:32, 5:7] = 1
                wr.add_object(f, 1, pixels=60, width_m=0.02, thin=True, label="rod")
            inst[10:20, 20:30] = 2
            wr.add_object(f, 2, pixels=100, width_m=1.0, thin=False, label="box")
            wr.append(depth, timestamp_ns=f, instances=inst)
        wr.commit()
    return name


@pytest.fixture
def split_store(tmp_path: Path):
    store = create_store(tmp_path / "s.zarr", height=36, width=48)
    for i in range(10):
        add_sequence(store, f"seq{i}", 20 + 7 * i, kind="sim" if i % 2 else "realsense", rods=i % 3 != 0, seed=i)
    return store
