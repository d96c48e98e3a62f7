"""How the thin-structure proposer's settings were chosen, and what they give on held-out worlds.

Hypothesis: the proposer loses thin obstacles on stereo-like frames because the sensor breaks
each rod into pieces (none of which reaches 40 pixels or IoU 0.5 alone) and because its
opening threshold has no allowance for rasterisation; joining pieces and a one-pixel slack
should raise instance precision and recall within 6 m above 0.8 without hurting clean frames.

The settings are tuned on one set of worlds (``--tune-seed``, 1 world per preset) and the
chosen ones are reported on another (``--seed``, 2 worlds per preset): both stores are
rendered once into ``--out`` and reused. Each run of the grid prints instance precision and
recall within 6 m and at 6-10 m, on frames as rendered and with the simulated sensor noise.

Usage: python experiments/proposals.py [--out experiments/out/proposals] [--frames 40]
       [--grid cell_px=8,11,14 max_beside=0.25,0.35] [--held-out]
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

from depthkit.ingest.sim import ingest_sim
from depthkit.label.score import ScoreConfig, ScoreReport, score_store
from depthkit.label.score_figure import score_table
from depthkit.store import Store, create_store, open_store

PRESETS = ("sparse", "medium", "dense")


def worlds(path: Path, seed: int, n_worlds: int, frames: int) -> Store:
    """The store of `n_worlds` worlds per preset of `seed`, rendered once."""
    if path.exists():
        return open_store(path)
    store = create_store(path)
    for preset in PRESETS:
        ingest_sim(store, preset=preset, worlds=n_worlds, frames_per_world=frames, seed=seed)
    return store


def near_far(report: ScoreReport) -> str:
    near, far = report.band_total([0, 1]), report.band_total([2])
    return (
        f"< 6 m P {near.precision:.2f} R {near.recall:.2f} ({near.instances} inst.)  "
        f"6-10 m P {far.precision:.2f} R {far.recall:.2f} ({far.instances} inst.)"
    )


def parse_grid(items: list[str]) -> dict[str, list[float]]:
    grid: dict[str, list[float]] = {}
    for item in items:
        name, _, values = item.partition("=")
        grid[name] = [float(v) if "." in v else int(v) for v in values.split(",")]
    return grid


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("experiments/out/proposals"))
    ap.add_argument("--frames", type=int, default=40, help="frames per tuning world (held-out: 50)")
    ap.add_argument("--tune-seed", type=int, default=7)
    ap.add_argument("--seed", type=int, default=1, help="seed of the held-out worlds")
    ap.add_argument("--grid", nargs="*", default=[], help="NAME=V1,V2 ... over thin_candidates' settings")
    ap.add_argument("--held-out", action="store_true", help="score the defaults on the held-out worlds")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.held_out:
        store = worlds(args.out / f"held-{args.seed}.zarr", args.seed, 2, 50)
        for noise in (False, True):
            report = score_store(store, ScoreConfig(sensor_noise=noise, seed=args.seed))
            print("sensor noise" if noise else "as rendered")
            print(score_table(report))
        return
    store = worlds(args.out / f"tune-{args.tune_seed}.zarr", args.tune_seed, 1, args.frames)
    grid = parse_grid(args.grid)
    for values in itertools.product(*grid.values()) if grid else [()]:
        options = dict(zip(grid, values, strict=True))
        rows = [
            near_far(score_store(store, ScoreConfig(sensor_noise=noise, seed=0, proposer=options)))
            for noise in (True, False)
        ]
        print(f"{options or 'defaults'}\n  sensor noise: {rows[0]}\n  as rendered:  {rows[1]}", flush=True)


if __name__ == "__main__":
    main()
