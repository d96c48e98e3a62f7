"""Make ``docs/view.png``: what `depthkit view` shows of a frame, as a PNG from the same data.

A simulated dense world is rendered with sensor noise into a fresh store (`ingest_sim`); for three frames with
thin obstacles the picture has the depth, the valid mask, the instances (thin ones yellow)
and the seVAE weights as the `.rrd` view colours them (`depthkit.view.store.weight_heat`).

Usage: python docs/view_png.py [OUT.png]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from depthkit import viz
from depthkit.ingest.sim import ingest_sim
from depthkit.label.weights import WeightConfig, shard_weights, thin_instance_ids
from depthkit.store import open_store
from depthkit.view.store import heat_scale, weight_heat


def main() -> None:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("view.png")
    with tempfile.TemporaryDirectory(prefix="depthkit-view-png-") as tmp:
        ingest_sim(Path(tmp) / "s.zarr", preset="dense", worlds=1, frames_per_world=24, seed=3, sensor_noise=True)
        picture(Path(tmp) / "s.zarr", out)
    print(f"wrote {out}")


def picture(path: Path, out: Path) -> None:
    store = open_store(path)
    shard = store.shard(store.shard_ids()[0])
    arrays = shard.read(["depth", "valid", "instances"])
    thin = thin_instance_ids(shard.objects(), 0, shard.n_frames, include_proposals=False)
    nu = shard_weights(shard)
    picks = np.argsort([-(nu[i] > 1).sum() for i in range(shard.n_frames)], kind="stable")[:3]
    rows = []
    for i in sorted(picks.tolist()):
        depth = arrays["depth"][i].astype(np.float32) * store.meta.depth_unit_m
        tiles = [
            viz.label_tile(viz.colorize_depth(depth, store.meta.max_depth_m, arrays["valid"][i]), f"frame {i}: depth"),
            viz.label_tile(viz.colorize_mask(arrays["valid"][i]), "valid"),
            viz.label_tile(viz.colorize_instances(arrays["instances"][i], thin[i].tolist()), "instances (thin yellow)"),
            viz.label_tile(weight_heat(nu[i], heat_scale(WeightConfig())), f"seVAE weights (max {nu[i].max():.0f})"),
        ]
        rows.extend(tiles)
    viz.save_png(out, viz.grid(rows, columns=4))


if __name__ == "__main__":
    main()
