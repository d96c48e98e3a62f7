"""What is in a store: shards, frames per source kind, labels, size and compression."""

from __future__ import annotations

from typing import Any

import numpy as np

from depthkit.store import format as fmt
from depthkit.store.store import Store

__all__ = ["summarize"]


def summarize(store: Store) -> dict[str, Any]:
    """A JSON-ready summary of `store` (what ``depthkit info`` prints)."""
    kinds: dict[str, dict[str, int]] = {}
    shards = []
    stored = 0
    raw = 0
    for shard in store.shards():
        n = shard.n_frames
        labeled = shard.labeled_frames()
        k = kinds.setdefault(shard.kind, {"shards": 0, "frames": 0, "labeled_frames": 0})
        k["shards"] += 1
        k["frames"] += n
        k["labeled_frames"] += labeled
        size = shard.nbytes_stored()
        stored += size
        per_frame = sum(
            int(np.prod((store.meta.height, store.meta.width, *trailing))) * np.dtype(dtype).itemsize
            for name, (dtype, trailing) in fmt.FRAME_ARRAYS.items()
            if shard.has(name)
        )
        raw += n * (per_frame + 8)
        shards.append(
            {
                "id": shard.id,
                "kind": shard.kind,
                "sequence": shard.sequence,
                "frames": n,
                "labeled_frames": labeled,
                "bytes": size,
            }
        )
    frames = sum(k["frames"] for k in kinds.values())
    return {
        "path": store.path,
        "format": fmt.FORMAT,
        "version": store.meta.version,
        "height": store.meta.height,
        "width": store.meta.width,
        "depth_unit_m": store.meta.depth_unit_m,
        "max_depth_m": store.meta.max_depth_m,
        "shards": len(shards),
        "frames": frames,
        "labeled_frames": sum(k["labeled_frames"] for k in kinds.values()),
        "kinds": kinds,
        "bytes_on_disk": stored,
        "compression_ratio": round(raw / stored, 2) if stored else None,
        "stale_staging": store.stale_staging(),
        # claimed, never committed (object stores) and rewrite leases: 'depthkit gc' removes them
        "unfinished": [u.to_dict() for u in store.unfinished()],
        "parked": [
            {
                "shard": f"{p.root}/{p.shard_id}",
                "state": "missing" if p.missing else "obsolete" if p.replaced else "replacing",
            }
            for p in store.parked()
        ],
        "shard_list": shards,
    }
