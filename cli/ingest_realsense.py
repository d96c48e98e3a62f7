"""``depthkit ingest realsense``: librealsense and realsense-ros recordings (ROS1/ROS2 bags, MCAP)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cli.common import (
    AT_LEAST_1,
    NON_NEGATIVE,
    Bounds,
    SchedulerArg,
    StorageOptionArg,
    WorkersArg,
    add_command,
    parallel,
    say,
    storage_options,
)

__all__ = ["register"]


def realsense(
    store: Annotated[str, typer.Argument(help="Store path or URL (created with default geometry if absent)")],
    recordings: Annotated[list[Path], typer.Argument(help=".bag, .db3, .mcap files or ROS2 bag folders")],
    depth_topic: Annotated[str | None, typer.Option(help="Depth topic, where several exist")] = None,
    color_topic: Annotated[str | None, typer.Option(help="Colour topic, where several exist")] = None,
    every: Annotated[int, typer.Option(help="Keep every N-th depth frame"), AT_LEAST_1] = 1,
    min_interval: Annotated[
        float, typer.Option(help="Keep frames at least this many seconds apart"), NON_NEGATIVE
    ] = 0.0,
    max_frames: Annotated[int | None, typer.Option(help="At most this many frames per recording"), AT_LEAST_1] = None,
    depth_units: Annotated[
        float | None,
        typer.Option(help="Metres per raw depth unit (default: the recording's, else 0.001)"),
        Bounds(0, 1, low_open=True),
    ] = None,
    intrinsics: Annotated[
        str | None, typer.Option(help="fx,fy,cx,cy at the recording's resolution (overrides camera_info)")
    ] = None,
    fit: Annotated[str, typer.Option(help="crop (keep aspect) or stretch to the store size")] = "crop",
    replace: Annotated[bool, typer.Option(help="Re-ingest recordings already in the store")] = False,
    bad_frames: Annotated[
        str,
        typer.Option(help="skip (count and leave out) or fail on a corrupt frame or damaged chunk inside a recording"),
    ] = "skip",
    fail_fast: Annotated[bool, typer.Option(help="Stop a batch at the first recording that fails")] = False,
    recover: Annotated[
        bool,
        typer.Option(
            help="Read what a cut-short recording holds (.bag without index, .mcap without summary, "
            "ROS2 folder without metadata.yaml)"
        ),
    ] = False,
    align_color: Annotated[
        bool | None,
        typer.Option(help="Register colour into the depth frame (default: on where extrinsics are recorded)"),
    ] = None,
    far: Annotated[
        str, typer.Option(help="Depth beyond the store's max: clip to it (valid) or store invalid")
    ] = "clip",
    storage_option: StorageOptionArg = None,
    workers: WorkersArg = None,
    scheduler: SchedulerArg = None,
) -> None:
    """Ingest librealsense / realsense-ros recordings, one shard per recording."""
    from depthkit.ingest.errors import IngestError
    from depthkit.ingest.ros import IngestOptions, ingest_many, parse_intrinsics
    from depthkit.store import create_store

    options = IngestOptions(
        depth_topic=depth_topic,
        color_topic=color_topic,
        every=every,
        min_interval_s=min_interval,
        max_frames=max_frames,
        depth_units_m=depth_units,
        intrinsics=parse_intrinsics(intrinsics) if intrinsics else None,
        fit=fit,  # type: ignore[arg-type]  # checked by IngestOptions.check
        replace=replace,
        bad_frames=bad_frames,  # type: ignore[arg-type]  # checked by IngestOptions.check
        fail_fast=fail_fast,
        recover=recover,
        align_color=align_color,
        far=far,  # type: ignore[arg-type]  # checked by IngestOptions.check
    )
    options.check()
    parallel(workers, scheduler)  # the pair checked before the store is opened
    # a new store appears with its first committed shard, so a failed run leaves none and
    # never deletes one that another process may be writing into
    target = create_store(store, exist_ok=True, storage_options=storage_options(storage_option))
    results = ingest_many(
        target,
        recordings,
        options,
        say=say,
        workers=workers,
        scheduler=scheduler,
        storage_options=storage_options(storage_option),
    )
    done = [r for r in results if not r.skipped and not r.failed]
    failed = [r for r in results if r.failed]
    skipped = len(results) - len(done) - len(failed)
    bad = sum(r.skipped_frames for r in done)
    left_out = f"; {bad} bad frame(s) left out (--bad-frames skip)" if bad else ""
    say(f"{sum(r.n_frames for r in done)} frames from {len(done)} recording(s); {skipped} skipped{left_out}")
    if failed:
        names = ", ".join(r.path.name for r in failed)
        raise IngestError(f"{len(failed)} of {len(results)} recording(s) failed ({names}); see the table above")


def register(app: typer.Typer) -> None:
    """Add ``ingest realsense`` to `app`."""
    add_command(app, "ingest realsense", realsense)
