"""The ``depthkit`` application: every CLI module adds its commands with `cli.common.add_command`."""

from __future__ import annotations

import typer

from cli import cpn, data, demo, episodes, ingest_nyu, ingest_realsense, ingest_sim, label, train
from cli import store as store_commands
from cli import view as view_command

__all__ = ["app", "main"]

app = typer.Typer(
    name="depthkit",
    help="Depth-camera data to training data for learned collision avoidance.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    # plain help: option names whole at 80 columns and flags without a value placeholder
    rich_markup_mode=None,
)
for _module in (
    store_commands,
    ingest_realsense,
    ingest_nyu,
    ingest_sim,
    label,
    data,
    episodes,
    train,
    cpn,
    view_command,
    demo,
):
    _module.register(app)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
