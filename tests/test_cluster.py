"""Tasks in this process and on a local Dask cluster of two worker processes."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from depthkit.cluster import TaskOutcome, error_line, failed, local_cluster, run_tasks
from depthkit.errors import CorruptDataError, InputError

# Task functions live at module level: worker processes import them by name.


def square_unless_bad(item: int) -> dict[str, int]:
    """A small summary, or the errors a recording can raise."""
    if item == 3:
        raise CorruptDataError(f"rec-{item}.bag: frame 7 is damaged (CRC32C mismatch)")
    if item == 5:
        raise ValueError(f"odd value {item}\nsecond line never shown")
    return {"item": item, "square": item * item, "pid": os.getpid()}


def slower_first(item: int) -> int:
    time.sleep(0.05 * (4 - item))  # the first items finish last
    return item


def fails_on_one(item: int) -> int:
    if item == 1:
        raise InputError("rec-1: no depth stream")
    return item


def waits_for_the_test(task: tuple[int, str]) -> int:
    """Item 1 fails at once; the others wait for a mark the test leaves after the batch returns."""
    item, mark = task
    deadline = time.monotonic() + 60
    while item != 1 and not os.path.exists(mark) and time.monotonic() < deadline:
        time.sleep(0.01)
    return fails_on_one(item)


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    """One LocalCluster of 2 processes shared by this module's tests (it takes seconds to start)."""
    with local_cluster(2) as cluster:
        yield str(cluster.scheduler_address)


def _check_batch(outcomes: list[TaskOutcome[Any]]) -> None:
    assert [o.label for o in outcomes] == [f"rec-{i}" for i in range(7)]
    assert [o.ok for o in outcomes] == [True, True, True, False, True, False, True]
    assert outcomes[3].error == "rec-3.bag: frame 7 is damaged (CRC32C mismatch)"  # depthkit's own: as raised
    assert outcomes[5].error == "ValueError: odd value 5"  # anything else: type and first line
    assert [o.summary["square"] for o in outcomes if o.ok and o.summary] == [0, 1, 4, 16, 36]
    assert outcomes[3].summary is None
    assert [o.label for o in failed(outcomes)] == ["rec-3", "rec-5"]


def test_in_process_a_failure_does_not_stop_the_rest() -> None:
    outcomes = run_tasks(square_unless_bad, range(7), label=lambda i: f"rec-{i}")
    _check_batch(outcomes)
    assert {o.summary["pid"] for o in outcomes if o.summary} == {os.getpid()}


def test_on_dask_a_failure_does_not_stop_the_rest(scheduler: str) -> None:
    outcomes = run_tasks(square_unless_bad, range(7), scheduler=scheduler, label=lambda i: f"rec-{i}")
    _check_batch(outcomes)
    assert os.getpid() not in {o.summary["pid"] for o in outcomes if o.summary}  # ran in the workers


def test_on_dask_outcomes_keep_input_order(scheduler: str) -> None:
    outcomes = run_tasks(slower_first, list(range(4)), scheduler=scheduler)
    assert [(o.label, o.summary) for o in outcomes] == [("0", 0), ("1", 1), ("2", 2), ("3", 3)]


@pytest.mark.parametrize("where", ["here", "dask"])
def test_fail_fast_reports_the_rest_as_not_run(scheduler: str, where: str, tmp_path: Path) -> None:
    mark = tmp_path / "batch-returned"
    try:  # item 2 cannot finish before the batch returns: which ends first is not a race
        outcomes = run_tasks(
            waits_for_the_test,
            [(1, str(mark)), (2, str(mark))],
            fail_fast=True,
            scheduler=scheduler if where == "dask" else None,
        )
    finally:
        mark.touch()  # lets a cancelled task still running on a worker end
    assert [o.error for o in outcomes] == ["rec-1: no depth stream", "not run: an earlier task failed (--fail-fast)"]
    here = run_tasks(fails_on_one, [0, 1, 2, 3], fail_fast=True)
    assert [o.ok for o in here] == [True, False, False, False]
    assert [o.error for o in here[1:]] == ["rec-1: no depth stream"] + [
        "not run: an earlier task failed (--fail-fast)"
    ] * 2


def test_workers_start_their_own_local_cluster() -> None:
    outcomes = run_tasks(square_unless_bad, [2, 3], workers=2, progress=False)
    assert outcomes[0].summary is not None and outcomes[0].summary["square"] == 4
    assert outcomes[0].summary["pid"] != os.getpid()
    assert outcomes[1].error == "rec-3.bag: frame 7 is damaged (CRC32C mismatch)"


def test_no_items_no_cluster() -> None:
    assert run_tasks(square_unless_bad, [], workers=2) == []


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"workers": 2, "scheduler": "tcp://127.0.0.1:8786"}, "not both"), ({"workers": 0}, "at least 1")],
)
def test_bad_options_are_input_errors(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(InputError, match=match):
        run_tasks(square_unless_bad, [1], **kwargs)


def test_error_line() -> None:
    assert error_line(KeyError("shard")) == "KeyError: 'shard'"
    assert error_line(RuntimeError()) == "RuntimeError"
    assert error_line(InputError("a.bag: empty\nmore")) == "a.bag: empty"
