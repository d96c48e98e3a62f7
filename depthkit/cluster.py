"""Run one task per recording, scene, world or shard: in this process, or on Dask.

Batch commands (ingest, episodes collect, label auto, encode) hand `run_tasks` a module-level
function and their items. Without options the tasks run here one after another; with
``--workers N`` on a local Dask cluster of N processes; with ``--scheduler tcp://host:8786``
on a running one, across machines. Either way each task writes whole shards straight into
the store and returns only a small summary, so no frame ever passes through the client,
and a task that fails becomes a `TaskOutcome` naming its item while the others go on (the
rule of a batch on one process).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from depthkit.errors import DepthkitError, InputError
from depthkit.progress import make_progress

__all__ = ["DASK_HINT", "TaskOutcome", "error_line", "failed", "local_cluster", "run_tasks"]

T = TypeVar("T")
R = TypeVar("R")

DASK_HINT = "pip install 'depthkit[dask]'"
_NOT_RUN = "not run: an earlier task failed (--fail-fast)"


@dataclass(frozen=True)
class TaskOutcome(Generic[R]):
    """One task's result: its item's label, and either its summary or a one-line error."""

    label: str
    summary: R | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def error_line(exc: BaseException) -> str:
    """The one line a failed task reports: depthkit's errors as they are, others with their type."""
    text = str(exc).strip()
    line = text.splitlines()[0] if text else ""
    if isinstance(exc, DepthkitError) and line:
        return line
    return f"{type(exc).__name__}: {line}" if line else type(exc).__name__


def failed(outcomes: Sequence[TaskOutcome[Any]]) -> list[TaskOutcome[Any]]:
    return [o for o in outcomes if not o.ok]


def _call(fn: Callable[[T], R], item: T) -> tuple[bool, Any]:
    """Run one task where it is scheduled; only a summary or an error line travels back."""
    try:
        return True, fn(item)
    except Exception as exc:  # the task's own failure: reported, the batch goes on
        return False, error_line(exc)


def run_tasks(
    fn: Callable[[T], R],
    items: Sequence[T],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    label: Callable[[T], str] = str,
    description: str = "tasks",
    progress: bool = True,
    fail_fast: bool = False,
) -> list[TaskOutcome[R]]:
    """``fn(item)`` for every item; outcomes in the order of `items`.

    `fn` must be importable by name (defined at module level) and its summaries small and
    picklable: they are all the client receives. With neither `workers` nor `scheduler`
    the tasks run in this process. `fail_fast` stops at the first failure; the tasks not
    yet finished are reported as not run.
    """
    if workers is not None and scheduler is not None:
        raise InputError("give --workers or --scheduler, not both")
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    items = list(items)
    labels = [label(item) for item in items]
    if not items:
        return []
    bar = make_progress()
    bar.disable = bar.disable or not progress
    task = bar.add_task(description, total=len(items), rate="")
    if workers is None and scheduler is None:
        with bar:
            results = _run_here(fn, items, fail_fast, lambda: bar.advance(task))
    else:
        with _client(workers, scheduler) as client, bar:  # the bar once the cluster is there
            results = _run_dask(client, fn, items, fail_fast, lambda: bar.advance(task))
    return [
        TaskOutcome(name, summary=value) if ok else TaskOutcome(name, error=str(value))
        for name, (ok, value) in zip(labels, results, strict=True)
    ]


def _run_here(
    fn: Callable[[T], R], items: list[T], fail_fast: bool, step: Callable[[], None]
) -> list[tuple[bool, Any]]:
    results: list[tuple[bool, Any]] = []
    for item in items:
        if fail_fast and results and not results[-1][0]:
            results.append((False, _NOT_RUN))
            continue
        results.append(_call(fn, item))
        step()
    return results


def _run_dask(
    client: Any, fn: Callable[[T], R], items: list[T], fail_fast: bool, step: Callable[[], None]
) -> list[tuple[bool, Any]]:
    from dask.distributed import as_completed

    futures = [client.submit(_call, fn, item, pure=False, retries=0) for item in items]
    index = {f.key: i for i, f in enumerate(futures)}
    results: list[tuple[bool, Any] | None] = [None] * len(items)
    try:
        for future in as_completed(futures):
            i = index[future.key]
            if future.status == "finished":
                results[i] = future.result()
            elif future.status == "cancelled":
                results[i] = (False, _NOT_RUN)
            else:  # the worker died, or the task could not be sent or run there
                results[i] = (False, error_line(future.exception()))
            step()
            if fail_fast and not results[i][0]:  # type: ignore[index]
                client.cancel([f for f in futures if not f.done()])
    finally:
        client.cancel([f for f in futures if not f.done()])  # Ctrl-C, or an error here: nothing left running
    return [r if r is not None else (False, _NOT_RUN) for r in results]


@contextmanager
def _client(workers: int | None, scheduler: str | None) -> Iterator[Any]:
    try:
        from dask.distributed import Client
    except ImportError:
        raise InputError(f"--workers and --scheduler run tasks on Dask, which is not installed ({DASK_HINT})") from None
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"{scheduler}: cannot reach the Dask scheduler ({error_line(exc)})") from None
        with client:
            yield client
        return
    assert workers is not None
    with local_cluster(workers) as cluster, Client(cluster) as client:
        yield client


def local_cluster(workers: int) -> Any:
    """A Dask ``LocalCluster`` of `workers` single-threaded processes on loopback, no dashboard.

    The scheduler's remaining HTTP routes (health, metrics) take a free port, never 8787, so
    several clusters (or a real dashboard) can coexist on one machine.
    """
    try:
        import dask
        from dask.distributed import LocalCluster
    except ImportError:
        raise InputError(f"--workers runs tasks on Dask, which is not installed ({DASK_HINT})") from None
    # the workers' sampling profiler takes the GIL from the task every few milliseconds, which
    # slows GIL-bound tasks (world generation, pose sampling) noticeably on a busy machine
    with dask.config.set({"distributed.worker.profile.enabled": False}):
        return LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
            silence_logs=logging.ERROR,
        )
