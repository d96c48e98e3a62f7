"""Concurrent writers: two ingests racing to create one store (one of them failing), and two
ingests of the same recording into one store. Each trial starts both at once, as forks."""

from __future__ import annotations

from pathlib import Path

import pytest

from depthkit.samples.ros import write_recording
from depthkit.store import open_store
from tests.ingest.ros import test_bad_input as bags
from tests.ingest.ros.helpers import K, as_units, depth_metres, small_store
from tests.reliability.helpers import shard_digests, start_command


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("recordings")
    return {
        "good": write_recording(d / "good.bag", as_units(depth_metres(25), 0.001), intrinsics=K),
        "other": write_recording(d / "other.bag", as_units(depth_metres(25, seed=5), 0.001), intrinsics=K),
        "bad": bags.corrupt(d),
    }


def _both(tmp: Path, a: list[str], b: list[str]) -> tuple[tuple[int | None, str], tuple[int | None, str]]:
    logs = (tmp / "a.log", tmp / "b.log")
    procs = [start_command(a, logs[0]), start_command(b, logs[1])]
    for p in procs:
        p.join(timeout=300)
    return (procs[0].exitcode, logs[0].read_text()), (procs[1].exitcode, logs[1].read_text())


@pytest.mark.parametrize("trial", range(3))
def test_new_store_one_writer_failing(tmp_path: Path, recordings: dict[str, Path], trial: int) -> None:
    """The failing ingest must not delete the store the other one is committing into."""
    store = tmp_path / "new.zarr"
    (good, good_log), (bad, bad_log) = _both(
        tmp_path,
        ["ingest", "realsense", str(store), str(recordings["good"]), str(recordings["other"])],
        ["ingest", "realsense", str(store), str(recordings["bad"])],
    )
    assert good == 0, good_log
    assert bad == 2 and str(recordings["bad"]) in bad_log and "Traceback" not in bad_log, bad_log
    st = open_store(store)
    assert len(st.shard_ids()) == 2
    for shard in st.shards():
        assert shard.read(["depth"])["depth"].shape[0] == 25


@pytest.mark.parametrize("trial", range(2))
def test_same_recording_twice(tmp_path: Path, recordings: dict[str, Path], trial: int) -> None:
    """Both succeed: one commits, the one that loses the race counts the recording as already there."""
    store = tmp_path / "s.zarr"
    small_store(store)
    args = ["ingest", "realsense", str(store), str(recordings["good"])]
    (a, a_log), (b, b_log) = _both(tmp_path, args, args)
    assert (a, b) == (0, 0), (a_log, b_log)
    assert len(shard_digests(store)) == 1
    assert "1 skipped" in a_log + b_log, (a_log, b_log)
    assert not open_store(store).stale_staging()
