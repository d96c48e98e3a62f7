"""``depthkit split`` and ``depthkit export``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal, cast

import typer

from cli.common import (
    FRACTION,
    NON_NEGATIVE,
    POSITIVE,
    SEED,
    StorageOptionArg,
    add_command,
    is_side,
    say,
    storage_options,
)

__all__ = ["register"]


def split(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    val: Annotated[float, typer.Option(help="Fraction of frames for validation"), FRACTION] = 0.2,
    seed: Annotated[int, typer.Option(help="Seed of the assignment"), SEED] = 0,
    by: Annotated[str, typer.Option(help="sequence (no leaks between sides) or frame")] = "sequence",
    name: Annotated[str, typer.Option(help="Name of the split; several may coexist")] = "default",
    ignore_official: Annotated[bool, typer.Option(help="Ignore NYU's official split")] = False,
    replace: Annotated[bool, typer.Option("--replace", help="Make anew a split of that name that exists")] = False,
    storage_option: StorageOptionArg = None,
) -> None:
    """Make a deterministic train/val split and keep it in the store."""
    from depthkit.data.splits import make_split, split_table, split_warnings  # torch: only where needed
    from depthkit.progress import make_progress
    from depthkit.store import open_store

    s = open_store(store, "a", storage_options(storage_option))
    by_value: Literal["sequence", "frame"] = "frame" if by == "frame" else "sequence"
    if by not in ("sequence", "frame"):
        from depthkit.data.errors import DataError

        raise DataError(f"{store}: --by must be 'sequence' or 'frame', got {by!r}")
    n_shards = len(s.shard_ids())
    with make_progress() as progress:
        # by sequence every shard is read twice: to assign its sequence, then to count its frames
        task = progress.add_task("split", total=n_shards * (2 if by_value == "sequence" else 1), rate="")
        sp = make_split(
            s,
            name=name,
            val=val,
            seed=seed,
            by=by_value,
            use_official=not ignore_official,
            replace=replace,
            on_shard=lambda _sid: progress.advance(task),
        )
        table = split_table(s, sp, on_shard=lambda _sid: progress.advance(task))
    say(f"split {sp.name!r} of {store} (val {val:.0%}, by {by}):")
    say(f"  {'kind':10s} {'train':>8s} {'val':>8s} {'train lab.':>10s} {'val lab.':>9s} {'val %':>7s} {'off':>7s}")
    for r in table:
        say(
            f"  {r['kind']:10s} {r['train']:8d} {r['val']:8d} {r['train_labeled']:10d} {r['val_labeled']:9d} "
            f"{r['val_ratio'] * 100:6.1f}% {r['off_target'] * 100:+6.1f}%"
        )
    for line in split_warnings(sp, table):
        typer.echo(f"warning: {line}", err=True)


def export(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    out: Annotated[Path, typer.Argument(help="Output file (hdf5) or folder (zarr), local")],
    split: Annotated[str, typer.Option(help="Split name")] = "default",
    side: Annotated[str, typer.Option(help="train or val")] = "train",
    format: Annotated[str, typer.Option(help="hdf5 or zarr")] = "hdf5",
    depth: Annotated[str, typer.Option(help="uint16 (store units) or float32 (metres)")] = "uint16",
    w_const: Annotated[float, typer.Option(help="Weighting W_const"), POSITIVE] = 6000.0,
    nu_min: Annotated[float, typer.Option(help="Weighting ν_min"), POSITIVE] = 15.0,
    p_min: Annotated[int, typer.Option(help="Weighting p_min"), NON_NEGATIVE] = 40,
    proposals: Annotated[bool, typer.Option("--proposals", help="Weigh proposed thin labels too")] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing export")] = False,
    storage_option: StorageOptionArg = None,
) -> None:
    """Export one side of a split with depth, valid, weights, instances and index."""
    from depthkit.data import export_split
    from depthkit.data.errors import DataError
    from depthkit.data.export import DepthDtype, Format
    from depthkit.label.weights import WeightConfig
    from depthkit.store import open_store

    if not is_side(side):
        raise DataError(f"{out}: --side must be train or val, got {side!r}")
    path = export_split(
        open_store(store, storage_options=storage_options(storage_option)),
        out,
        split=split,
        side=side,
        format=cast(Format, format),  # export_split validates format and depth
        depth_dtype=cast(DepthDtype, depth),
        weights=WeightConfig(w_const, nu_min, p_min),
        include_proposals=proposals,
        overwrite=overwrite,
    )
    say(f"wrote {path}")


def register(app: typer.Typer) -> None:
    """Add ``split`` and ``export`` to `app`."""
    add_command(app, "split", split)
    add_command(app, "export", export)
