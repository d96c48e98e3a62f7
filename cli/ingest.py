"""``depthkit ingest ...``: one command per source kind, each in its own module."""

from __future__ import annotations

import typer

__all__ = ["ingest_app"]

ingest_app = typer.Typer(help="Bring recordings, datasets and simulated scenes into a store.", no_args_is_help=True)
