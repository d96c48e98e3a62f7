"""``depthkit ingest nyu``."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from cli.common import SchedulerArg, StorageOptionArg, WorkersArg, add_command, parallel, say, storage_options

__all__ = ["register"]


class DepthChoice(StrEnum):
    raw = "raw"
    filled = "filled"


class FitChoice(StrEnum):
    crop = "crop"
    stretch = "stretch"


class FarChoice(StrEnum):
    clip = "clip"
    invalid = "invalid"


def nyu(
    store: Annotated[str, typer.Argument(help="Store path or URL (created if missing)")],
    mat: Annotated[Path, typer.Argument(help="nyu_depth_v2_labeled.mat (MATLAB v7.3)")],
    splits: Annotated[Path | None, typer.Option(help="Official splits.mat (MATLAB v5), kept in attrs")] = None,
    depth: Annotated[DepthChoice, typer.Option(help="rawDepths (with holes) or the in-painted depths")] = (
        DepthChoice.raw
    ),
    fit: Annotated[FitChoice, typer.Option(help="Crop to the store's aspect ratio or stretch")] = FitChoice.crop,
    frames: Annotated[str | None, typer.Option(help="Frame range START:STOP, 0-based, e.g. 0:100")] = None,
    replace: Annotated[bool, typer.Option(help="Re-ingest shards already in the store")] = False,
    far: Annotated[
        FarChoice, typer.Option(help="Depth beyond the store's max: clip to it (valid) or store invalid")
    ] = FarChoice.clip,
    storage_option: StorageOptionArg = None,
    workers: WorkersArg = None,
    scheduler: SchedulerArg = None,
) -> None:
    """NYU Depth v2 labeled set: one shard per scene, objects with class names."""
    from depthkit.ingest.nyu import ingest_nyu

    parallel(workers, scheduler)  # the pair checked before the store is opened
    result = ingest_nyu(
        store,
        mat,
        splits=splits,
        depth=depth.value,
        fit=fit.value,
        frames=frames,
        replace=replace,
        far=far.value,
        storage_options=storage_options(storage_option),
        workers=workers,
        scheduler=scheduler,
    )
    say(
        f"{mat}: {result.scenes} scene(s); wrote {len(result.written)} shard(s), {result.frames} frames; "
        f"{len(result.skipped)} already in {store}"
    )


def register(app: typer.Typer) -> None:
    """Add ``ingest nyu`` to `app`."""
    add_command(app, "ingest nyu", nyu)
