"""``depthkit label auto | export | import``: thin-obstacle labels."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cli.common import (
    AT_LEAST_1,
    POSITIVE,
    SEED,
    Bounds,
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
    max_width_m: Annotated[
        float, typer.Option("--max-width-m", help="Thin below this cross-section (m)"), POSITIVE
    ] = 0.05,
    shard: Annotated[str | None, typer.Option("--shard", help="Only this shard")] = None,
    propose_: Annotated[
        bool, typer.Option("--propose/--no-propose", help="Also propose thin structures on unlabeled frames")
    ] = False,
    min_pixels: Annotated[int, typer.Option("--min-pixels", help="Smallest proposal in pixels"), AT_LEAST_1] = 40,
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
                f"{sum(c['frames'] for c in found)} unlabeled frames"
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
        say(f"  {proposed.total('proposals')} proposals on {proposed.total('frames')} unlabeled frames")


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
    max_json_mb: Annotated[
        float, typer.Option("--max-json-mb", help="Refuse a larger COCO file unread (MB)"), POSITIVE
    ] = 512,
    storage_option: StorageOptionArg = None,
) -> None:
    """Read COCO masks back as thin-obstacle instances, replacing those frames' labels atomically."""
    from depthkit.label import import_coco
    from depthkit.store import open_store

    done = import_coco(
        open_store(store, "a", storage_options(storage_option)), coco_json, max_bytes=int(max_json_mb * 1e6)
    )
    say(f"imported {sum(done.values())} instances into {len(done)} shard(s)")


def score(
    store: Annotated[str, typer.Argument(help="Store path or URL with true thin instances (simulated worlds)")],
    out: Annotated[
        Path | None, typer.Option("--out", help="Folder for score.json and a picture per sampled frame")
    ] = None,
    json_: Annotated[bool, typer.Option("--json", help="Print the score as JSON instead of a table")] = False,
    sensor_noise: Annotated[
        bool, typer.Option("--sensor-noise", help="Add the simulated stereo noise before proposing")
    ] = False,
    frames: Annotated[
        int | None, typer.Option("--frames", help="Frames per shard, evenly spread (default: all)"), AT_LEAST_1
    ] = None,
    pictures: Annotated[int, typer.Option("--pictures", help="Frames drawn into --out"), Bounds(0, 10_000)] = 8,
    max_width_m: Annotated[
        float, typer.Option("--max-width-m", help="Thin below this cross-section (m)"), POSITIVE
    ] = 0.05,
    min_pixels: Annotated[int, typer.Option("--min-pixels", help="Smallest proposal in pixels"), AT_LEAST_1] = 40,
    iou: Annotated[
        float, typer.Option("--iou", help="Mask IoU at which a proposal finds an instance"), Bounds(0, 1, low_open=True)
    ] = 0.5,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the sensor noise"), SEED] = 0,
    shard: Annotated[list[str] | None, typer.Option("--shard", help="Only these shards (repeatable)")] = None,
    storage_option: StorageOptionArg = None,
) -> None:
    """Run the proposer on labelled frames (depth only) and score it against the true thin instances."""
    import json

    from depthkit.label.score import ScoreConfig, scorable_shards, score_store
    from depthkit.label.score_figure import score_table, write_score_pictures
    from depthkit.progress import make_progress
    from depthkit.store import open_store

    cfg = ScoreConfig(
        max_width_m=max_width_m,
        min_pixels=min_pixels,
        iou=iou,
        sensor_noise=sensor_noise,
        seed=seed,
        frames_per_shard=frames,
    )
    s = open_store(store, storage_options=storage_options(storage_option))
    ids = scorable_shards(s, shard)
    total = sum(min(s.shard(i).n_frames, frames or s.shard(i).n_frames) for i in ids)
    with make_progress() as progress:
        task = progress.add_task("label score", total=total, rate="")
        report = score_store(
            s, cfg, ids or shard, pictures=pictures if out else 0, on_frame=lambda: progress.advance(task)
        )
    result = report.to_dict()
    if out is not None:
        from depthkit.figures import _write

        _write(out / "score.json", (json.dumps(result, indent=2) + "\n").encode())
        drawn = write_score_pictures(report, out, s.meta.max_depth_m)
    say(json.dumps(result, indent=2) if json_ else score_table(report))
    if out is not None:
        say(f"wrote {out / 'score.json'} and {len(drawn)} picture(s)")


def suggest(
    store: Annotated[str, typer.Argument(help="Store path or URL with proposals (label auto --propose)")],
    out: Annotated[Path, typer.Option("--out", help="Folder for images/ and annotations/ (as label export writes)")],
    count: Annotated[int, typer.Option("--count", help="Frames to suggest"), Bounds(1, 1_000_000)] = 50,
    seed: Annotated[int, typer.Option("--seed", help="Seed that breaks ties"), SEED] = 0,
    min_gap: Annotated[
        int, typer.Option("--min-gap", help="Frames between two suggestions of a shard"), Bounds(0, 1_000_000)
    ] = 10,
    shard: Annotated[list[str] | None, typer.Option("--shard", help="Only these shards (repeatable)")] = None,
    model: Annotated[
        Path | None,
        typer.Option("--model", help="Current seVAE checkpoint: rank up frames whose proposals it reconstructs worst"),
    ] = None,
    storage_option: StorageOptionArg = None,
) -> None:
    """Pick the unlabelled frames most worth labelling and export them with proposals to correct."""
    from depthkit.label import export_coco
    from depthkit.label.suggest import SuggestConfig, suggest_frames
    from depthkit.progress import make_progress
    from depthkit.store import open_store

    cfg = SuggestConfig(count=count, seed=seed, min_gap=min_gap)
    options = storage_options(storage_option)
    s = open_store(store, storage_options=options)
    for sid in shard or []:
        s.shard(sid)  # one line naming a shard that is not there
    errors = None
    if model is not None:
        from depthkit.eval.proposal_error import proposal_errors

        with make_progress() as progress:
            task = progress.add_task("reconstruction error", total=None, rate="")
            errors = proposal_errors(
                store,
                model,
                shard,
                on_batch=lambda done, total: progress.update(task, completed=done, total=total),
                storage_options=options,
            )
    chosen = suggest_frames(s, cfg, shard, errors)
    frames: dict[str, list[int]] = {}
    for c in chosen:
        frames.setdefault(c.shard, []).append(c.frame)
    with make_progress() as progress:
        task = progress.add_task("label suggest", total=len(chosen), rate="")
        path = export_coco(s, out, frames=frames, on_frame=lambda: progress.advance(task))
    for c in chosen:
        error = "" if c.error != c.error else f", reconstruction error {c.error:.2f}x the median"
        say(f"{c.shard} frame {c.frame}: {c.proposals} proposals ({c.uncertain} uncertain), {c.pixels} pixels{error}")
    if len(chosen) < count:
        say(f"only {len(chosen)} unlabelled frames are {min_gap} or more frames apart (--min-gap)")
    say(f"wrote {len(chosen)} frames of {len(frames)} shard(s) and {path}")


def register(app: typer.Typer) -> None:
    """Add ``label auto``, ``label export`` and ``label import`` to `app`."""
    add_command(app, "label auto", auto)
    add_command(app, "label export", export)
    add_command(app, "label import", import_)
    add_command(app, "label score", score)
    add_command(app, "label suggest", suggest)
