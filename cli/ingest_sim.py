"""``depthkit ingest sim``: render procedural worlds into a store."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated

import typer

from cli.common import add_command, say

__all__ = ["register"]


class Preset(StrEnum):
    sparse = "sparse"
    medium = "medium"
    dense = "dense"


class Backend(StrEnum):
    egl = "egl"
    osmesa = "osmesa"


def sim(
    store: Annotated[str, typer.Argument(help="Store path (created if missing)")],
    preset: Annotated[Preset, typer.Option(help="Obstacle density (the paper's radii)")] = Preset.medium,
    worlds: Annotated[int, typer.Option(help="Number of worlds, one shard each")] = 1,
    frames_per_world: Annotated[int, typer.Option(help="Frames rendered along a flight through each world")] = 64,
    seed: Annotated[int, typer.Option(help="Seed; the same seed gives the same data")] = 0,
    sensor_noise: Annotated[bool, typer.Option(help="Stereo-like noise, shadows, thin dropouts")] = False,
    backend: Annotated[Backend, typer.Option(help="Offscreen OpenGL backend")] = Backend.egl,
    replace: Annotated[bool, typer.Option(help="Re-render shards that already exist")] = False,
) -> None:
    """Render simulated worlds (depth + instance ids, thin obstacles labeled) into a store."""
    from depthkit.ingest.sim import ingest_sim

    ids = ingest_sim(
        store,
        preset=preset.value,
        worlds=worlds,
        frames_per_world=frames_per_world,
        seed=seed,
        sensor_noise=sensor_noise,
        backend=backend.value,
        replace=replace,
    )
    say(f"{len(ids)} shard(s) in {store}: {', '.join(ids)}")


def register(app: typer.Typer) -> None:
    """Add ``ingest sim`` to `app`."""
    add_command(app, "ingest sim", sim)
