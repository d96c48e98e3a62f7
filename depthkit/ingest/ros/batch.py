"""Ingesting several recordings, each its own atomic unit, with a closing table.

A recording that fails (corrupt, unreadable, no depth) costs only itself: nothing of it is
left in the store, the batch goes on with the next (unless ``fail_fast``), and the final
table says what became of each. A recording another process committed meanwhile counts
as already in the store (skipped), not as a failure.

With ``workers``/``scheduler`` each recording is one Dask task (`RecordingTask`,
`ingest_one`) that writes its shard from where it runs; the client gets only results.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from depthkit.errors import DepthkitError
from depthkit.ingest.errors import IngestError
from depthkit.ingest.ros.ingest import ingest_recording
from depthkit.ingest.ros.options import IngestOptions, IngestResult
from depthkit.ingest.ros.pipeline import ProgressBars
from depthkit.ingest.ros.reader import recording_paths
from depthkit.store import Store, StoreMeta, writable_store

__all__ = ["RecordingTask", "ingest_many", "ingest_one", "results_table"]


def _reason(path: Path, message: str) -> str:
    """An error's message without the leading path the table already shows."""
    prefix = f"{path}: "
    return message[len(prefix) :] if message.startswith(prefix) else message


def _failed(path: Path, message: str) -> IngestResult:
    return IngestResult(path, "", 0, False, message, error=_reason(path, message))


@dataclass(frozen=True)
class RecordingTask:
    """One recording of a batch, to be ingested into the store at `store` wherever it runs."""

    store: str
    path: Path
    options: IngestOptions
    meta: StoreMeta
    storage_options: dict[str, Any] | None = field(default=None, compare=False)


def ingest_one(task: RecordingTask) -> dict[str, Any]:
    """One recording as a task: its shard committed from here, its result as a small dict."""
    store = writable_store(task.store, task.meta, task.storage_options)
    r = ingest_recording(store, task.path, task.options)
    return {
        "shard_id": r.shard_id,
        "n_frames": r.n_frames,
        "skipped": r.skipped,
        "message": r.message,
        "color_frames": r.color_frames,
        "skipped_frames": r.skipped_frames,
    }


def _on_dask(
    store: Store,
    recordings: list[Path],
    opts: IngestOptions,
    workers: int | None,
    scheduler: str | None,
    storage_options: dict[str, Any] | None,
) -> list[IngestResult]:
    from depthkit.cluster import run_tasks

    tasks = [RecordingTask(store.path, p.resolve(), opts, store.meta, storage_options) for p in recordings]
    outcomes = run_tasks(
        ingest_one,
        tasks,
        workers=workers,
        scheduler=scheduler,
        label=lambda t: t.path.name,
        description="recordings",
        fail_fast=opts.fail_fast,
    )
    results = []
    for p, o in zip(recordings, outcomes, strict=True):
        if o.summary is None:
            error = (o.error or "failed").replace(f"{p.resolve()}: ", f"{p}: ", 1)  # as the task saw it
            if len(recordings) == 1:
                raise IngestError(error)
            results.append(_failed(p, error))
        else:
            summary = dict(o.summary, message=o.summary["message"].replace(f"{p.resolve()}: ", f"{p}: ", 1))
            results.append(IngestResult(p, **summary))
    return results


def results_table(results: Sequence[IngestResult]) -> str:
    """One row per recording: its name, frames stored and its shard, or why it failed."""
    rows = [("recording", "frames", "shard / reason")]
    for r in results:
        if r.failed:
            rows.append((str(r.path), "-", f"FAILED: {r.error}"))
        elif r.skipped:
            rows.append((str(r.path), "0", f"{r.shard_id} (already in the store)"))
        else:
            bad = f" ({r.skipped_frames} bad frames skipped)" if r.skipped_frames else ""
            rows.append((str(r.path), str(r.n_frames), r.shard_id + bad))
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    return "\n".join(f"{a:<{w0}}  {b:>{w1}}  {c}" for a, b, c in rows)


def ingest_many(
    store: Store,
    paths: Sequence[str | Path],
    options: IngestOptions | None = None,
    *,
    say: Callable[[str], None] = print,
    workers: int | None = None,
    scheduler: str | None = None,
    storage_options: dict[str, Any] | None = None,
) -> list[IngestResult]:
    """Ingest several recordings (folders of .bag files expand), one progress bar each and a total.

    A single recording's error is raised as it is. In a batch each failure is returned as a
    result with `error` set (``options.fail_fast`` stops at the first) and a table closes
    the run; callers decide the exit status from `IngestResult.failed`. With `workers` or
    `scheduler` the recordings are Dask tasks (`depthkit.cluster`), one progress bar over them.
    """
    from depthkit.progress import make_progress

    opts = options or IngestOptions()
    opts.check()
    recordings: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise IngestError(f"{p}: no such file or folder")
        recordings.extend(recording_paths(p))
    single = len(recordings) == 1
    if workers is not None or scheduler is not None:
        results = _on_dask(store, recordings, opts, workers, scheduler, storage_options)
        for r in results:
            say(r.message)
        if not single:
            say(results_table(results))
        return results
    results = []
    with make_progress() as progress:
        bars = ProgressBars(progress)
        try:
            for p in recordings:
                bars.begin(p.name)
                try:
                    result = ingest_recording(store, p, opts, on_frame=bars.advanced, on_plan=bars.planned)
                except DepthkitError as exc:
                    if single:
                        raise
                    result = _failed(p, str(exc))
                    progress.update(bars.task, total=1, completed=0, rate="failed")
                if result.skipped:
                    progress.update(bars.task, total=1, completed=1, rate="skipped")
                results.append(result)
                say(result.message)
                if result.failed and opts.fail_fast:
                    break
        except BaseException:
            for task in list(progress.task_ids):  # the error's one line stands alone
                progress.remove_task(task)
            raise
    if not single:
        for p in recordings[len(results) :]:
            results.append(_failed(p, f"{p}: not attempted (--fail-fast stopped the batch)"))
        say(results_table(results))
    return results
