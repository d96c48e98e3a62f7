"""``depthkit demo``: the whole pipeline on built-in data."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cli.common import add_command, say

__all__ = ["register"]


def demo(
    out: Annotated[Path, typer.Argument(help="Folder for the demo's store and pictures")] = Path("demo-out"),
) -> None:
    """Run the pipeline on built-in data and show where the results are."""
    from depthkit.demo import run_demo

    run_demo(out, say=say)


def register(app: typer.Typer) -> None:
    """Add ``demo`` to `app`."""
    add_command(app, "demo", demo)
