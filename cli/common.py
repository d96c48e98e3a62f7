"""Shared CLI helpers: error reporting, console output and the STORE options every command shares."""

from __future__ import annotations

import errno
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from functools import wraps
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, ParamSpec, TypeGuard, TypeVar

import typer

from depthkit.errors import DepthkitError, InputError

if TYPE_CHECKING:
    from depthkit.cluster import TaskOutcome
    from depthkit.data.splits import Side

P = ParamSpec("P")
R = TypeVar("R")

__all__ = [
    "GROUPS",
    "SchedulerArg",
    "StorageOptionArg",
    "WorkersArg",
    "add_command",
    "is_side",
    "os_error_line",
    "parallel",
    "run_batch",
    "say",
    "storage_options",
    "task_table",
    "user_errors",
]

# The command groups (``depthkit ingest ...``) and their help. A group appears on the
# root app when `add_command` adds its first command.
GROUPS = {
    "ingest": "Bring recordings, datasets and simulated scenes into a store.",
    "label": "Thin-obstacle labels: decide from width, propose, round-trip with CVAT.",
    "episodes": "Collision episodes in simulation and CPN datapoints.",
    "train": "Train models from a store.",
    "eval": "Evaluate trained models.",
}

# Parameters that name the place a command writes to, in the order they are tried when an
# OS error does not say which file it concerns (a full disk, for one).
_PLACE_PARAMS = ("store", "episodes", "out", "out_dir", "destination")


def _check_storage_options(pairs: list[str] | None) -> list[str] | None:
    """Reject a malformed ``key=value`` while the command line is parsed, before any work starts."""
    if not pairs:
        return pairs
    try:
        storage_options(pairs)
    except InputError as exc:
        raise typer.BadParameter(str(exc).removeprefix("--storage-option ")) from None
    return pairs


# The one way a command that takes STORE is told how to reach it: ``-S endpoint_url=...``
# repeated as needed, on top of what the environment, ``AWS_*`` and ``~/.aws`` give.
StorageOptionArg = Annotated[
    list[str] | None,
    typer.Option(
        "--storage-option",
        "-S",
        metavar="KEY=VALUE",
        callback=_check_storage_options,
        help="Option for an object-store STORE (repeatable; dotted keys nest), e.g. endpoint_url=http://127.0.0.1:9000",
        show_default=False,
    ),
]


def storage_options(pairs: list[str] | None) -> dict[str, Any]:
    """The ``--storage-option`` pairs of a command as the storage options `open_store` takes."""
    from depthkit.store.location import parse_storage_options  # zarr: only in the commands that open a store

    return parse_storage_options(pairs or [])


# One task per recording, scene, world or shard on Dask (`depthkit.cluster.run_tasks`).
WorkersArg = Annotated[
    int | None, typer.Option("--workers", help="Run the tasks on a local Dask cluster of N processes")
]
SchedulerArg = Annotated[
    str | None, typer.Option("--scheduler", help="Run the tasks on this Dask scheduler (tcp://host:8786)")
]


def parallel(workers: int | None, scheduler: str | None) -> bool:
    """Whether ``--workers``/``--scheduler`` ask for the tasks to run on Dask (checked before
    the command opens or creates anything)."""
    if workers is not None and scheduler is not None:
        raise InputError("give --workers or --scheduler, not both")
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    return workers is not None or scheduler is not None


def task_table(outcomes: Sequence[TaskOutcome[Any]], what: str, describe: Callable[[Any], str]) -> str:
    """One row per task: its unit (`what`: recording, world...), and what `describe` says of
    its summary, or why it failed."""
    rows = [(what, "result")] + [(o.label, describe(o.summary) if o.ok else f"FAILED: {o.error}") for o in outcomes]
    w0 = max(len(r[0]) for r in rows)
    return "\n".join(f"{a:<{w0}}  {b}" for a, b in rows)


def run_batch(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    *,
    workers: int | None,
    scheduler: str | None,
    label: Callable[[Any], str],
    what: str,
    describe: Callable[[Any], str],
    fail_fast: bool = False,
) -> list[TaskOutcome[Any]]:
    """Run `tasks` on Dask, print their table, and fail (exit 2) if any task did, after the rest ran."""
    from depthkit.cluster import failed, run_tasks

    outcomes = run_tasks(
        fn, tasks, workers=workers, scheduler=scheduler, label=label, description=f"{what}s", fail_fast=fail_fast
    )
    say(task_table(outcomes, what, describe))
    bad = failed(outcomes)
    if bad:
        names = ", ".join(o.label for o in bad)
        raise DepthkitError(f"{len(bad)} of {len(outcomes)} {what}(s) failed ({names}); see the table above")
    return outcomes


def say(message: str) -> None:
    typer.echo(message)


def is_side(value: str) -> TypeGuard[Side]:
    """Whether a ``--side`` value names a side of a split, ``train`` or ``val``."""
    return value in ("train", "val")


def _file_in_the_way(path: Path) -> Path | None:
    """The first existing component of `path` (itself included) that is not a folder."""
    for p in (*reversed(path.parents), path):
        if p.exists() and not p.is_dir():
            return p
    return None


def os_error_line(exc: OSError, params: Mapping[str, Any] | None = None) -> str:
    """One line for an OS error: the path it concerns (or the command's store) and the reason.

    Read-only stores, full disks, files where folders belong: the environment, not depthkit,
    and nothing a traceback would help with. Writers clean what they staged before this.
    """
    reason = exc.strerror or str(exc) or type(exc).__name__
    if exc.filename is not None:
        path = os.fsdecode(exc.filename)
        if exc.errno in (errno.ENOTDIR, errno.EEXIST):
            blocker = _file_in_the_way(Path(path))
            if blocker is not None:
                return f"{blocker}: is a file, where a folder is needed"
        if exc.filename2 is not None:
            return f"{path} -> {os.fsdecode(exc.filename2)}: {reason}"
        return f"{path}: {reason}"
    for name in _PLACE_PARAMS:
        value = (params or {}).get(name)
        if isinstance(value, str | Path):
            return f"{value}: {reason}"
    return reason


def user_errors(func: Callable[P, R]) -> Callable[P, R]:
    """Turn depthkit's user errors and OS errors into one line on stderr and exit code 2."""

    @wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return func(*args, **kwargs)
        except DepthkitError as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise typer.Exit(code=2) from None
        except OSError as exc:
            print(f"error: {os_error_line(exc, kwargs)}", file=sys.stderr)
            raise typer.Exit(code=2) from None
        except KeyboardInterrupt:
            print("interrupted: nothing was committed for the shard in progress", file=sys.stderr)
            raise typer.Exit(code=130) from None

    return wrapper


def add_command(app: typer.Typer, path: str, func: Callable[..., None]) -> None:
    """Add `func` to the root `app` as ``depthkit PATH`` ("info", "train sevae"), with user errors
    as one line and exit code 2: the one way every CLI module registers its commands.

    A command that takes STORE takes ``storage_option: StorageOptionArg`` too and hands
    ``storage_options(storage_option)`` on to where the store is opened, so that every store
    can be an object-store URL (tests/cli/test_storage_options.py holds every command to it).
    """
    *group, name = path.split()
    if len(group) > 1:
        raise ValueError(f"{path!r}: commands nest one group deep at most")
    target = _group(app, group[0]) if group else app
    target.command(name)(user_errors(func))


def _group(app: typer.Typer, name: str) -> typer.Typer:
    for info in app.registered_groups:
        if info.name == name and info.typer_instance is not None:
            return info.typer_instance
    sub = typer.Typer(help=GROUPS[name], no_args_is_help=True)
    app.add_typer(sub, name=name)
    return sub
