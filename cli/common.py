"""Shared CLI helpers: error reporting, console output and the STORE options every command shares."""

from __future__ import annotations

import errno
import inspect
import math
import os
import sys
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import wraps
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, ParamSpec, TypeGuard, TypeVar, Union, get_args, get_origin

import typer
from typer.core import TyperArgument, TyperCommand
from typer.models import ArgumentInfo, OptionInfo

from depthkit.errors import DepthkitError, InputError

if TYPE_CHECKING:
    from depthkit.cluster import TaskOutcome
    from depthkit.data.splits import Side

P = ParamSpec("P")
R = TypeVar("R")

__all__ = [
    "AT_LEAST_1",
    "BATCH",
    "FRACTION",
    "GROUPS",
    "MAX_WORKERS",
    "NON_NEGATIVE",
    "POSITIVE",
    "SEED",
    "SPEED",
    "WORKERS",
    "Bounds",
    "DepthkitCommand",
    "SchedulerArg",
    "StorageOptionArg",
    "WorkersArg",
    "add_command",
    "checked_numbers",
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

# More processes than this is a typo, not a machine: a local cluster of them never starts.
MAX_WORKERS = 1024


@dataclass(frozen=True)
class Bounds:
    """Where a numeric option's values must lie, put in its ``Annotated[...]`` next to the
    ``typer.Option``: `add_command` checks it (and that every float is finite) before the
    command runs, so a value outside never reaches a store, a checkpoint or a cluster."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False  # `low` itself is outside: positive rather than 0 or more
    high_open: bool = False

    def holds(self, value: float) -> bool:
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return self.high is None or (value < self.high if self.high_open else value <= self.high)

    def describe(self) -> str:
        if self.low == 0 and self.low_open and self.high is None:
            return "positive"
        if self.low == 0 and not self.low_open and self.high is None:
            return "0 or more"
        if self.low is not None and self.high is not None and not (self.low_open or self.high_open):
            return f"between {_number(self.low)} and {_number(self.high)}"
        parts = []
        if self.low is not None:
            parts.append(f"{'above' if self.low_open else 'at least'} {_number(self.low)}")
        if self.high is not None:
            parts.append(f"{'below' if self.high_open else 'at most'} {_number(self.high)}")
        return " and ".join(parts)


def _number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else f"{value:g}"


POSITIVE = Bounds(0, low_open=True)
NON_NEGATIVE = Bounds(0)
AT_LEAST_1 = Bounds(1)
FRACTION = Bounds(0, 1, low_open=True, high_open=True)
SEED = Bounds(0, 2**32 - 1)  # what numpy's and torch's generators all take
WORKERS = Bounds(1, MAX_WORKERS)
BATCH = Bounds(1, 65536)  # frames or datapoints per step
SPEED = Bounds(0, 100, low_open=True)  # m/s: faster, one integration step leaves every world


@dataclass(frozen=True)
class _NumberCheck:
    label: str  # the option as the user typed it (--lr) or the argument (EPISODE)
    is_float: bool
    bounds: Bounds | None


def _number_type(annotation: Any) -> type | None:
    """int or float for a numeric parameter (optional or repeatable), else None."""
    if get_origin(annotation) in (Union, types.UnionType):
        inner = [a for a in get_args(annotation) if a is not type(None)]
        annotation = inner[0] if len(inner) == 1 else None
    if get_origin(annotation) in (list, tuple):
        inner = list(dict.fromkeys(a for a in get_args(annotation) if a is not Ellipsis))
        annotation = inner[0] if len(inner) == 1 else None
    return annotation if annotation in (int, float) else None


def _label(name: str, info: Any) -> str:
    if isinstance(info, ArgumentInfo):
        return name.upper()
    # in ``Annotated[..., typer.Option("--name")]`` the first name sits in `default` until typer moves it
    given = [info.default, *(info.param_decls or ())] if isinstance(info, OptionInfo) else []
    decls = [d.strip() for decl in given if isinstance(decl, str) for d in decl.split("/")]
    return next((d for d in decls if d.startswith("--")), "--" + name.replace("_", "-"))


def _number_checks(func: Callable[..., Any]) -> dict[str, _NumberCheck]:
    hints = typing.get_type_hints(func, include_extras=True)
    checks: dict[str, _NumberCheck] = {}
    for name, param in inspect.signature(func).parameters.items():
        annotation, metadata = hints.get(name, param.annotation), [param.default]
        if get_origin(annotation) is Annotated:
            annotation, *extra = get_args(annotation)
            metadata = [*extra, param.default]
        bounds = next((m for m in metadata if isinstance(m, Bounds)), None)
        kind = _number_type(annotation)
        if kind is None:
            if bounds is not None:
                raise TypeError(f"{func.__name__}({name}): Bounds on a parameter that is not a number")
            continue
        if kind is float or bounds is not None:
            info = next((m for m in metadata if isinstance(m, OptionInfo | ArgumentInfo)), None)
            checks[name] = _NumberCheck(_label(name, info), kind is float, bounds)
    return checks


def checked_numbers(func: Callable[P, R]) -> Callable[P, R]:
    """`func` refusing, before it starts, a float that is not finite (nan, inf, 1e400) and a
    number outside its `Bounds`: an `InputError` naming the option."""
    checks = _number_checks(func)

    @wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        for name, check in checks.items():
            given = kwargs.get(name)
            for value in given if isinstance(given, list | tuple) else [given]:
                if not isinstance(value, int | float):  # None: not given
                    continue
                if check.is_float and not math.isfinite(value):
                    raise InputError(f"{check.label} must be a finite number, got {value}")
                if check.bounds is not None and not check.bounds.holds(value):
                    raise InputError(f"{check.label} must be {check.bounds.describe()}, got {value}")
        return func(*args, **kwargs)

    return wrapper


class DepthkitCommand(TyperCommand):
    """A command whose usage line and help name its arguments as the README does (STORE, [OUT]),
    and whose unreadable option values are one line, as every other user error."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        for param in self.params:
            if isinstance(param, TyperArgument) and param.metavar is None and param.name:
                param.metavar = param.name.upper()

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        """A value typer cannot read as its type (``--height 1e20``, ``--preset crowded``) is one
        line as well; a missing argument keeps typer's usage text, which says what to give."""
        try:
            return list(super().parse_args(ctx, args))
        except typer.BadParameter as exc:
            if type(exc).__name__ == "MissingParameter":
                raise
            print(f"error: {exc.format_message()}", file=sys.stderr)
            raise typer.Exit(code=2) from None

    def collect_usage_pieces(self, ctx: Any) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if isinstance(param, TyperArgument):
                name = str(param.metavar) + ("..." if param.nargs != 1 else "")
                pieces.append(name if param.required else f"[{name}]")
        return pieces


def _check_storage_options(pairs: list[str] | None) -> list[str] | None:
    """Reject a malformed ``key=value`` while the command line is parsed, before any work starts."""
    if not pairs:
        return pairs
    try:
        storage_options(pairs)
    except InputError as exc:  # one line, as every user error, rather than a usage dump
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(code=2) from None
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
    int | None, typer.Option("--workers", help="Run the tasks on a local Dask cluster of N processes"), WORKERS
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
            print(f"error: {_remote_line(exc, kwargs) or exc}", file=sys.stderr)
            raise typer.Exit(code=2) from None
        except KeyboardInterrupt:
            print("interrupted: nothing was committed for the shard in progress", file=sys.stderr)
            raise typer.Exit(code=130) from None
        except BrokenPipeError:  # `depthkit info STORE | head`: the reader has what it wanted
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
            raise typer.Exit(code=0) from None
        except Exception as exc:  # an object store's failure, an OS error; anything else is a bug
            line = _remote_line(exc, kwargs) or (os_error_line(exc, kwargs) if isinstance(exc, OSError) else None)
            if line is None:
                raise
            print(f"error: {line}", file=sys.stderr)
            raise typer.Exit(code=2) from None

    return wrapper


def _remote_line(exc: BaseException, params: Mapping[str, Any]) -> str | None:
    """One line for an object-store failure of the command's STORE (unreachable endpoint, no
    credentials, no bucket), None when the command's store is local or `exc` is something else."""
    url = next(
        (v for n in _PLACE_PARAMS if isinstance(v := params.get(n), str) and "://" in v and not v.startswith("file:")),
        None,
    )
    if url is None:
        return None
    from depthkit.store.location import parse_storage_options, remote_error_line

    try:
        options = parse_storage_options(params.get("storage_option") or [])
    except InputError:
        options = {}
    return remote_error_line(exc, url, options)


def add_command(app: typer.Typer, path: str, func: Callable[..., None]) -> None:
    """Add `func` to the root `app` as ``depthkit PATH`` ("info", "train sevae"), with user errors
    as one line and exit code 2: the one way every CLI module registers its commands.

    Every float option must be finite and every option with `Bounds` within them, checked
    before `func` runs (`checked_numbers`); new options are held to it without a line of code.

    A command that takes STORE takes ``storage_option: StorageOptionArg`` too and hands
    ``storage_options(storage_option)`` on to where the store is opened, so that every store
    can be an object-store URL (tests/cli/test_storage_options.py holds every command to it).
    """
    *group, name = path.split()
    if len(group) > 1:
        raise ValueError(f"{path!r}: commands nest one group deep at most")
    target = _group(app, group[0]) if group else app
    target.command(name, cls=DepthkitCommand)(user_errors(checked_numbers(func)))


def _group(app: typer.Typer, name: str) -> typer.Typer:
    for info in app.registered_groups:
        if info.name == name and info.typer_instance is not None:
            return info.typer_instance
    sub = typer.Typer(help=GROUPS[name], no_args_is_help=True)
    app.add_typer(sub, name=name)
    return sub
