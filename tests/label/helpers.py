from __future__ import annotations

from pathlib import Path

import numpy as np

from depthkit.geometry import Intrinsics
from depthkit.samples.frames import synthetic_frames
from depthkit.store import ShardWriter, Source, Store, create_store

INTR = Intrinsics(252.9, 252.9, 239.5, 134.5)
SHA = "cd" * 32


def synthetic_store(
    path: Path,
    shard_id: str = "rec",
    n: int = 3,
    *,
    kind: str = "sim",
    color: bool = False,
    labels: bool = True,
    seed: int = 0,
    store: Store | None = None,
) -> Store:
    """A 270x480 store with one shard of synthetic frames (rods are thin, boxes are not)."""
    store = store or create_store(path)
    frames = synthetic_frames(n, seed=seed, fx=INTR.fx)
    rng = np.random.default_rng(seed)
    with ShardWriter(
        store,
        shard_id,
        source=Source(kind, f"test://{shard_id}", SHA),
        sequence=shard_id,
        intrinsics=INTR,
        with_color=color,
    ) as writer:
        for i, f in enumerate(frames):
            rgb = rng.integers(0, 256, (270, 480, 3), dtype=np.uint8) if color else None
            writer.append(f.depth_m, timestamp_ns=i, instances=f.instances if labels else None, color=rgb)
            if not labels:
                continue
            for k, width in f.widths_m.items():
                thin = k in f.thin_ids
                writer.add_object(
                    i, k, pixels=int((f.instances == k).sum()), width_m=width, thin=thin, label="rod" if thin else "box"
                )
        writer.commit()
    return store
