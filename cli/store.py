"""``depthkit init | info | check | gc | migrate | preview``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from cli.common import WORKERS, Bounds, StorageOptionArg, add_command, say, storage_options

__all__ = ["register"]

FRAME_SIDE = Bounds(1, 8192)  # what the store format allows (schemas/store.schema.json)


def init(
    store: Annotated[str, typer.Argument(help="Path or URL of the new store")],
    height: Annotated[int, typer.Option(help="Frame height in pixels"), FRAME_SIDE] = 270,
    width: Annotated[int, typer.Option(help="Frame width in pixels"), FRAME_SIDE] = 480,
    max_depth: Annotated[
        float, typer.Option(help="Sensor range in metres; farther is invalid"), Bounds(0, 1000, low_open=True)
    ] = 10.0,
    depth_unit: Annotated[
        float, typer.Option(help="Metres per stored depth unit"), Bounds(0, 1, low_open=True)
    ] = 0.001,
    storage_option: StorageOptionArg = None,
) -> None:
    """Create an empty store."""
    from depthkit.store import create_store  # zarr: only in the commands that open a store

    s = create_store(
        store,
        height=height,
        width=width,
        max_depth_m=max_depth,
        depth_unit_m=depth_unit,
        storage_options=storage_options(storage_option),
    )
    say(f"created {s.path} ({height}x{width}, max depth {max_depth} m)")


def info(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON")] = False,
    storage_option: StorageOptionArg = None,
) -> None:
    """Shards, frames per source kind, labeled frames, episodes, datapoint sets, latents, size on disk."""
    from depthkit.store.summary import summarize_store  # local stores: read without zarr

    summary = summarize_store(store, storage_options(storage_option))
    if as_json:
        say(json.dumps(summary, indent=2))
        return
    say(
        f"{summary['path']}: {summary['format']} v{summary['version']}, "
        f"{summary['height']}x{summary['width']}, max depth {summary['max_depth_m']} m"
    )
    episodes = summary["episodes"]
    if summary["shards"] or not episodes["shards"]:
        with_latents = summary["shards_with_latents"]
        latents = f", latents in {with_latents} of {summary['shards']} shards" if with_latents else ""
        say(f"  {summary['shards']} shards, {summary['frames']} frames, {summary['labeled_frames']} labeled{latents}")
    for kind, k in sorted(summary["kinds"].items()):
        say(f"  {kind:10s} {k['shards']:5d} shards {k['frames']:8d} frames {k['labeled_frames']:8d} labeled")
    if episodes["shards"]:
        say(
            f"  {episodes['shards']} episode shards, {episodes['episodes']} episodes, {episodes['steps']} steps, "
            f"latents in {episodes['with_latents']} of {episodes['shards']} shards"
        )
    for name, n in summary["datapoint_sets"].items():
        say(f"  datapoint set {name!r}: {n} datapoints")
    mb = summary["bytes_on_disk"] / 1e6
    ratio = summary["compression_ratio"]
    say(f"  {mb:.1f} MB on disk, " + (f"compression x{ratio}" if ratio is not None else "no frames stored yet"))
    for p in summary["parked"]:
        if p["state"] == "missing":
            say(
                f"  {p['shard']} is missing: a --replace was killed after parking it in .staging; "
                "the next write (or 'depthkit check --repair') reinstates it"
            )
    if summary["stale_staging"]:
        say(
            f"  {len(summary['stale_staging'])} unfinished shard(s) in .staging (from writers at work or "
            "killed ones; 'depthkit gc' removes those no running writer holds)"
        )
    for u in summary["unfinished"]:
        since = "no start time" if u["age_s"] is None else f"started {u['age_s']} s ago"
        fate = "finishes" if u["state"] == "ready" else "removes"
        say(f"  {u['path']}: unfinished ({u['state']}, {since}; never read; 'depthkit gc' {fate} it once old)")


def gc(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    older_than: Annotated[
        str, typer.Option("--older-than", help="Only what its writer started at least this long ago: 30s, 15m, 1h, 2d")
    ] = "1h",
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Only list what would be removed")] = False,
    storage_option: StorageOptionArg = None,
) -> None:
    """Remove what killed writers left (unfinished shards, staging folders), once old enough.

    What a running writer holds (its heartbeat is fresh) is never removed, however old.
    """
    from depthkit.store.gc import gc_store, parse_age

    age = parse_age(older_than)
    report = gc_store(store, age, dry_run=dry_run, storage_options=storage_options(storage_option))
    for path in report.finished:
        say(f"{'would finish' if dry_run else 'finished'} rewrite {path}")
    for path in report.removed:
        say(f"{'would remove' if dry_run else 'removed'} {path}")
    say(
        f"{report.store}: {len(report.removed)} removed, {len(report.finished)} rewrite(s) finished, "
        f"{len(report.kept)} younger than {older_than} left alone, {len(report.live)} held by writers at work"
        + (" (dry run)" if dry_run else "")
    )


def check(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    deep: Annotated[bool, typer.Option(help="Decode and checksum every chunk of every frame")] = False,
    repair: Annotated[bool, typer.Option(help="Reinstate shards parked by a killed --replace")] = False,
    workers: Annotated[int, typer.Option(help="Threads decoding with --deep"), WORKERS] = 2,
    storage_option: StorageOptionArg = None,
) -> None:
    """Verify every shard against the format; exit 1 when anything is wrong."""
    from depthkit.store.check import check_store

    report = check_store(
        store, deep=deep, repair=repair, workers=workers, storage_options=storage_options(storage_option)
    )
    say(report.table())
    if not report.ok:
        raise typer.Exit(code=1)


def migrate(
    store: Annotated[str, typer.Argument(help="Store path or URL (format 1 stores: local only)")],
    storage_option: StorageOptionArg = None,
) -> None:
    """Upgrade a store to the current format version."""
    from depthkit.store.migrate import migrate as run_migrations

    passed = run_migrations(store, storage_options(storage_option))
    say(f"{store}: migrated from version {passed[0]}" if passed else f"{store}: already at the current version")


def preview(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    out: Annotated[Path, typer.Argument(help="PNG file to write")],
    n: Annotated[int, typer.Option(help="Number of frames"), Bounds(1, 1024)] = 16,
    shard: Annotated[str | None, typer.Option(help="Only this shard")] = None,
    storage_option: StorageOptionArg = None,
) -> None:
    """Contact sheet of depth, valid mask and instances (thin ones highlighted)."""
    from depthkit.preview import preview as write_preview  # cv2, scipy: only here
    from depthkit.store import open_store

    path = write_preview(open_store(store, storage_options=storage_options(storage_option)), out, n=n, shard_id=shard)
    say(f"wrote {path}")


def register(app: typer.Typer) -> None:
    """Add ``init``, ``info``, ``check``, ``gc``, ``migrate`` and ``preview`` to `app`."""
    add_command(app, "init", init)
    add_command(app, "info", info)
    add_command(app, "check", check)
    add_command(app, "gc", gc)
    add_command(app, "migrate", migrate)
    add_command(app, "preview", preview)
