"""Shared CLI helpers: error reporting and console output."""

from __future__ import annotations

import errno
import os
import sys
from collections.abc import Callable, Mapping
from functools import wraps
from pathlib import Path
from typing import TYPE_CHECKING, Any, ParamSpec, TypeGuard, TypeVar

import typer

from depthkit.errors import DepthkitError

if TYPE_CHECKING:
    from depthkit.data.splits import Side

P = ParamSpec("P")
R = TypeVar("R")

__all__ = ["GROUPS", "add_command", "is_side", "os_error_line", "say", "user_errors"]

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
    as one line and exit code 2: the one way every CLI module registers its commands."""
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
