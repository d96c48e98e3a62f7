"""Running the stages of an ingest side by side: hashing, decoding, writing; progress bars."""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Generator, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

from depthkit.ingest.errors import IngestError
from depthkit.store.ids import file_sha256

__all__ = ["ProgressBars", "SourceHash", "prefetch"]

T = TypeVar("T")


class SourceHash:
    """The recording's sha256, computed in a thread while frames are decoded and written."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="depthkit-sha256")
        self._future: Future[str] = self._pool.submit(file_sha256, path)
        self._pool.shutdown(wait=False)

    def result(self) -> str:
        try:
            return self._future.result()
        except OSError as exc:
            raise IngestError(f"{self.path}: cannot read ({exc.strerror or exc})") from None


_DONE = object()


def prefetch(items: Iterator[T], depth: int = 8) -> Generator[T, None, None]:
    """Run `items` in a worker thread, `depth` ahead of the consumer; errors re-raise here."""
    q: queue.Queue[Any] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: Any) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in items:
                if not put(item):
                    return
            put(_DONE)
        except BaseException as exc:  # handed to the consumer, which re-raises it
            put(exc)

    worker = threading.Thread(target=work, name="depthkit-decode", daemon=True)
    worker.start()
    try:
        while True:
            item = q.get()
            if item is _DONE:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        worker.join()
        close = getattr(items, "close", None)
        if close is not None:
            close()


class ProgressBars:
    """One progress bar per recording plus a total, with a frames/s rate."""

    def __init__(self, progress: Any) -> None:
        self.progress = progress
        self.total = progress.add_task("total", total=None, rate="")
        self.task: Any = None
        self.start = 0.0
        self.planned_total = 0

    def begin(self, name: str) -> None:
        self.task = self.progress.add_task(name, total=None, rate="")

    def planned(self, n: int) -> None:
        self.start = time.perf_counter()
        self.progress.update(self.task, total=n)
        self.planned_total += n
        self.progress.update(self.total, total=self.planned_total)

    def advanced(self, k: int) -> None:
        dt = time.perf_counter() - self.start
        self.progress.update(self.task, completed=k, rate=f"{k / dt:.0f} frames/s" if dt > 0 else "")
        self.progress.advance(self.total)
