"""Shared CLI helpers: error reporting and console output."""

from __future__ import annotations

import sys
from collections.abc import Callable
from functools import wraps
from typing import TYPE_CHECKING, ParamSpec, TypeGuard, TypeVar

import typer

from depthkit.errors import DepthkitError

if TYPE_CHECKING:
    from depthkit.data.splits import Side

P = ParamSpec("P")
R = TypeVar("R")

__all__ = ["is_side", "say", "user_errors"]


def say(message: str) -> None:
    typer.echo(message)


def is_side(value: str) -> TypeGuard[Side]:
    """Whether a ``--side`` value names a side of a split, ``train`` or ``val``."""
    return value in ("train", "val")


def user_errors(func: Callable[P, R]) -> Callable[P, R]:
    """Turn depthkit's user errors into one line on stderr and exit code 2."""

    @wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return func(*args, **kwargs)
        except DepthkitError as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise typer.Exit(code=2) from None
        except KeyboardInterrupt:
            print("interrupted: nothing was committed for the shard in progress", file=sys.stderr)
            raise typer.Exit(code=130) from None

    return wrapper
