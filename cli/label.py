"""``depthkit label auto | export | import``: thin-obstacle labels."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cli.common import (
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


def auto(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    max_width_m: Annotated[float, typer.Option("--max-width-m", help="Thin below this cross-section (m)")] = 0.05,
    shard: Annotated[str | None, typer.Option("--shard", help="Only this shard")] = None,
    propose_: Annotated[
        bool, typer.Option("--propose/--no-propose", help="Also propose thin structures on unlabeled real frames")
    ] = False,
    min_pixels: Annotated[int, typer.Option("--min-pixels", help="Smallest proposal in pixels")] = 40,
    storage_option: StorageOptionArg = None,
    workers: WorkersArg = None,
    scheduler: SchedulerArg = None,
) -> None:
    """Set objects' thin flag from their measured width (sim objects keep their true width)."""
    from depthkit.label import label_auto, propose
    from depthkit.progress import make_progress
    from depthkit.store import open_store

    s = open_store(store, "a", storage_options(storage_option))
    if parallel(workers, scheduler):
        from depthkit.label.auto import label_one, label_tasks

        tasks = label_tasks(
            s,
            max_width_m,
            shard,
            propose=propose_,
            min_pixels=min_pixels,
            storage_options=storage_options(storage_option),
        )
        outcomes = run_batch(
            label_one,
            tasks,
            workers=workers,
            scheduler=scheduler,
            label=lambda t: t.shard_id,
            what="shard",
            describe=lambda c: ", ".join(f"{k} {v}" for k, v in c.items()),
        )
        counts = [o.summary for o in outcomes if o.summary is not None]
        say(
            f"{s.path}: {sum(c['thin'] for c in counts)} thin of {sum(c['objects'] for c in counts)} objects in "
            f"{len(counts)} shards ({sum(c['rewritten'] for c in counts)} rewritten)"
        )
        if propose_:
            found = [c for c in counts if "proposals" in c]
            say(
                f"  {sum(c['proposals'] for c in found)} proposals on "
                f"{sum(c['frames'] for c in found)} unlabeled real frames"
            )
        return
    n = 1 if shard else len(s.shard_ids())
    with make_progress() as progress:
        task = progress.add_task("label auto", total=n * (2 if propose_ else 1), rate="")
        report = label_auto(s, max_width_m, shard, on_shard=lambda _sid: progress.advance(task))
        proposed = (
            propose(s, max_width_m, shard, min_pixels=min_pixels, on_shard=lambda _sid: progress.advance(task))
            if propose_
            else None
        )
    say(
        f"{s.path}: {report.total('thin')} thin of {report.total('objects')} objects in "
        f"{len(report.shards)} shards ({report.total('rewritten')} rewritten)"
    )
    if proposed is not None:
        say(f"  {proposed.total('proposals')} proposals on {proposed.total('frames')} unlabeled real frames")


def export(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    out: Annotated[Path, typer.Argument(help="Folder for images/ and annotations/instances_default.json")],
    shard: Annotated[str | None, typer.Option("--shard", help="Only this shard")] = None,
    storage_option: StorageOptionArg = None,
) -> None:
    """Write frames and a COCO instances file (RLE masks, proposals included) for CVAT or Label Studio."""
    from depthkit.label import export_coco
    from depthkit.progress import make_progress
    from depthkit.store import open_store

    s = open_store(store, storage_options=storage_options(storage_option))
    total = s.shard(shard).n_frames if shard else sum(sh.n_frames for sh in s.shards())
    with make_progress() as progress:
        task = progress.add_task("export", total=total, rate="")
        path = export_coco(s, out, shard, on_frame=lambda: progress.advance(task))
    say(f"wrote {total} frames and {path}")


def import_(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    coco_json: Annotated[Path, typer.Argument(help="COCO instances JSON from the labeling tool")],
    storage_option: StorageOptionArg = None,
) -> None:
    """Read COCO masks back as thin-obstacle instances, replacing those frames' labels atomically."""
    from depthkit.label import import_coco
    from depthkit.store import open_store

    done = import_coco(open_store(store, "a", storage_options(storage_option)), coco_json)
    say(f"imported {sum(done.values())} instances into {len(done)} shard(s)")


def register(app: typer.Typer) -> None:
    """Add ``label auto``, ``label export`` and ``label import`` to `app`."""
    add_command(app, "label auto", auto)
    add_command(app, "label export", export)
    add_command(app, "label import", import_)
