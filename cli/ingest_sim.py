"""``depthkit ingest sim``: render procedural worlds into a store."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated

import typer

from cli.common import (
    AT_LEAST_1,
    SEED,
    SchedulerArg,
    StorageOptionArg,
    WorkersArg,
    add_command,
    parallel,
    run_batch,
    say,
    storage_options,
)

__all__ = ["register"]


class Preset(StrEnum):
    sparse = "sparse"
    medium = "medium"
    dense = "dense"


class Backend(StrEnum):
    egl = "egl"
    osmesa = "osmesa"


def sim(
    store: Annotated[str, typer.Argument(help="Store path or URL (created if missing)")],
    preset: Annotated[Preset, typer.Option(help="Obstacle density (the paper's radii)")] = Preset.medium,
    worlds: Annotated[int, typer.Option(help="Number of worlds, one shard each"), AT_LEAST_1] = 1,
    frames_per_world: Annotated[
        int, typer.Option(help="Frames rendered along a flight through each world"), AT_LEAST_1
    ] = 64,
    seed: Annotated[int, typer.Option(help="Seed; the same seed gives the same data"), SEED] = 0,
    sensor_noise: Annotated[bool, typer.Option(help="Stereo-like noise, shadows, thin dropouts")] = False,
    backend: Annotated[Backend, typer.Option(help="Offscreen OpenGL backend")] = Backend.egl,
    replace: Annotated[bool, typer.Option(help="Re-render shards that already exist")] = False,
    storage_option: StorageOptionArg = None,
    workers: WorkersArg = None,
    scheduler: SchedulerArg = None,
) -> None:
    """Render simulated worlds (depth + instance ids, thin obstacles labeled) into a store."""
    from depthkit.ingest.sim import ingest_sim

    if parallel(workers, scheduler):
        from depthkit.ingest.sim import ingest_world, sim_worlds
        from depthkit.store import writable_store

        tasks = sim_worlds(
            writable_store(store, storage_options=storage_options(storage_option)),
            preset.value,
            worlds,
            frames_per_world,
            seed,
            sensor_noise,
            backend.value,
            replace=replace,
            storage_options=storage_options(storage_option),
        )
        outcomes = run_batch(
            ingest_world,
            tasks,
            workers=workers,
            scheduler=scheduler,
            label=lambda t: t.name,
            what="world",
            describe=lambda s: (
                f"{s['shard']} (already in the store)" if s["skipped"] else f"{s['frames']} frames -> {s['shard']}"
            ),
        )
        say(f"{len(outcomes)} shard(s) in {store}: {', '.join(o.summary['shard'] for o in outcomes if o.summary)}")
        return
    ids = ingest_sim(
        store,
        preset=preset.value,
        worlds=worlds,
        frames_per_world=frames_per_world,
        seed=seed,
        sensor_noise=sensor_noise,
        backend=backend.value,
        replace=replace,
        storage_options=storage_options(storage_option),
    )
    say(f"{len(ids)} shard(s) in {store}: {', '.join(ids)}")


def register(app: typer.Typer) -> None:
    """Add ``ingest sim`` to `app`."""
    add_command(app, "ingest sim", sim)
