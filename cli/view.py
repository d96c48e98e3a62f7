"""``depthkit view``: a store's frames or episodes as an `.rrd` file for the Rerun viewer."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Annotated

import typer

from cli.common import StorageOptionArg, add_command, say, storage_options

__all__ = ["register"]


def view(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    out: Annotated[Path, typer.Option(help="The .rrd file to write (open it with 'rerun FILE.rrd')")],
    shards: Annotated[list[str] | None, typer.Option("--shards", help="Only these shards (repeatable)")] = None,
    frames: Annotated[str | None, typer.Option(help="Frames START:STOP within each shard or episode")] = None,
    episodes: Annotated[
        str | None, typer.Option(help="Collision episodes instead of frames: all, START:STOP or one episode number")
    ] = None,
    proposals: Annotated[bool, typer.Option("--proposals", help="Weigh proposed thin labels too")] = False,
    serve: Annotated[bool, typer.Option("--serve", help="Then serve it in the web viewer (until Ctrl-C)")] = False,
    storage_option: StorageOptionArg = None,
) -> None:
    """Per shard: depth with the camera's intrinsics (a point cloud in 3-D), colour, valid mask,
    instances with labels and thin flags, and the seVAE loss weights, on frame and sensor-time
    timelines. With --episodes: the world, the flown path, the held primitive, the collision
    point and the depth frames posed in 3-D."""
    from depthkit.progress import make_progress
    from depthkit.view import view_store
    from depthkit.view.rrd import require_rerun

    require_rerun()
    with make_progress() as progress:
        task = progress.add_task("view", total=None, rate="frames")  # the total is set before the first frame
        summary = view_store(
            store,
            out,
            shards=shards,
            frames=frames,
            episodes=episodes,
            include_proposals=proposals,
            progress=lambda n: progress.advance(task, n),
            on_total=lambda n: progress.update(task, total=n),
            storage_options=storage_options(storage_option),
        )
    what = "episodes" if episodes is not None else "shards"
    say(f"wrote {out}: {summary.n_frames} frames of {len(summary.frames)} {what}; open it with 'rerun {out}'")
    if serve:
        say("serving the web viewer; Ctrl-C stops it")
        subprocess.run([sys.executable, "-m", "rerun", str(out), "--web-viewer"], check=False)


def register(app: typer.Typer) -> None:
    """Add ``view`` to `app`."""
    add_command(app, "view", view)
