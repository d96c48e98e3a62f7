"""Progress bars for long operations (rich), silenced with ``DEPTHKIT_QUIET=1``."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Iterator
from types import TracebackType
from typing import TypeVar

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

__all__ = ["make_progress", "track"]

T = TypeVar("T")


def _quiet() -> bool:
    return os.environ.get("DEPTHKIT_QUIET", "") not in ("", "0")


class _Progress(Progress):
    """A rich `Progress` whose bars vanish when an error ends the command: its one line stands alone."""

    def __exit__(
        self, exc_type: type[BaseException] | None, exc_val: BaseException | None, exc_tb: TracebackType | None
    ) -> None:
        if exc_type is not None:
            for task in list(self.task_ids):
                self.remove_task(task)
            self.live.transient = True
            if not self.disable:
                self.live.stop()  # not `stop`: off a terminal it adds an empty line
            return
        super().__exit__(exc_type, exc_val, exc_tb)


def make_progress() -> Progress:
    """A progress display with one bar per task (e.g. per recording) plus a total."""
    from rich.console import Console

    return _Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=Console(file=sys.stderr),
        disable=_quiet(),
        transient=False,
    )


def track(items: Iterable[T], description: str, total: int | None = None) -> Iterator[T]:
    with make_progress() as progress:
        task = progress.add_task(description, total=total, rate="")
        for item in items:
            yield item
            progress.advance(task)
