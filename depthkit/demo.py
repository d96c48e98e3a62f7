"""The built-in demo: the pipeline end to end on data it makes itself."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

from depthkit.geometry import Intrinsics
from depthkit.preview import preview
from depthkit.store import ShardWriter, Source, create_store
from depthkit.store.summary import summarize
from depthkit.synthetic import synthetic_frames

__all__ = ["run_demo"]


def _synthetic_shard(store_path: Path, n_frames: int, seed: int) -> str:
    store = create_store(store_path, exist_ok=True)
    meta = store.meta
    config = {"generator": "depthkit.synthetic", "n": n_frames, "seed": seed, "hw": [meta.height, meta.width]}
    sha = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()
    shard_id = f"synthetic-{seed}"
    if shard_id in store.shard_ids():
        return shard_id
    intr = Intrinsics.from_fov(meta.width, meta.height, 87.0)
    frames = synthetic_frames(n_frames, meta.height, meta.width, fx=intr.fx, seed=seed, max_depth_m=meta.max_depth_m)
    with ShardWriter(store, shard_id, source=Source("sim", "depthkit:synthetic", sha), sequence=shard_id,
                     intrinsics=intr, extra={"config": config}) as writer:
        for i, f in enumerate(frames):
            writer.append(f.depth_m, timestamp_ns=i * 66_666_667, instances=f.instances)
            for inst, width in f.widths_m.items():
                pixels = int((f.instances == inst).sum())
                if pixels:
                    writer.add_object(i, inst, pixels=pixels, width_m=width, thin=inst in f.thin_ids,
                                      label="rod" if inst in f.thin_ids else "box")
        writer.commit()
    return shard_id


def run_demo(out_dir: str | Path, say: Callable[[str], None] = print) -> dict[str, Path]:
    """Build a store in `out_dir` from built-in data and write pictures of it; returns what was made."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    store_path = out / "store.zarr"
    say(f"store: {store_path}")
    for seed in (0, 1):
        sid = _synthetic_shard(store_path, 32, seed)
        say(f"  shard {sid}: committed")
    store = create_store(store_path, exist_ok=True)
    sheet = preview(store, out / "preview.png", n=8)
    summary = summarize(store)
    (out / "info.json").write_text(json.dumps(summary, indent=2))
    say(f"preview: {sheet}")
    say(f"summary: {out / 'info.json'} ({summary['frames']} frames, compression x{summary['compression_ratio']})")
    return {"store": store_path, "preview": sheet}
