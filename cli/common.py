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

__all__ = ["is_side", "os_error_line", "say", "user_errors"]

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
