"""The ``depthkit`` application."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cli import cpn, data, episodes, ingest_nyu, ingest_realsense, ingest_sim, label, train
from cli import store as store_commands
from cli import view as view_command
from cli.common import say, user_errors
from cli.ingest import ingest_app

__all__ = ["app", "main"]

app = typer.Typer(
    name="depthkit",
    help="Depth-camera data to training data for learned collision avoidance.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
store_commands.register(app)
app.add_typer(ingest_app, name="ingest")
ingest_realsense.register(ingest_app)
ingest_nyu.register(ingest_app)
ingest_sim.register(ingest_app)
label.register(app)
data.register(app)
episodes.register(app)
train.register(app)
cpn.register(app)
view_command.register(app)


@app.command()
@user_errors
def demo(
    out: Annotated[Path, typer.Argument(help="Folder for the demo's store and pictures")] = Path("demo-out"),
) -> None:
    """Run the pipeline on built-in data and show where the results are."""
    from depthkit.demo import run_demo

    run_demo(out, say=say)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
