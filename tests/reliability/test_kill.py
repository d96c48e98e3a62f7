"""kill -9 at random points of the commands that write: the store afterwards holds, for every
shard, what it held before or what an uninterrupted run writes, nothing in between, and the
same command run again finishes the job. Commands that replace (``--replace``, rebuilding a
datapoint set) may leave a unit parked between their two renames; the next writable open puts
it back, so those trials look after one.

The command runs in a child process started by a forkserver (a fork of a process that ran
torch can hang), in its own process group, and the whole group is killed, as the OOM killer
or a pulled plug would. A few trials run by default; ``-m slow`` runs 20 per command.
"""

from __future__ import annotations

import json
import random
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from depthkit.episodes.build import build_datapoints
from depthkit.label.coco import export_coco
from depthkit.samples.ros import write_recording
from depthkit.store import create_store, open_store
from depthkit.store import format as fmt
from tests.data.conftest import add_sequence
from tests.episodes.helpers import write_episodes
from tests.ingest.ros.helpers import K, as_units, depth_metres, small_store
from tests.reliability.helpers import run_killed, sevae_checkpoint, shard_digests

ROOTS = (fmt.SHARDS, fmt.EPISODES, fmt.DATAPOINTS)


def state(store: Path) -> dict[str, dict[str, str]]:
    return {root: shard_digests(store, root) for root in ROOTS}


@dataclass
class Op:
    """A command that writes, on a template store it is run against (copied per trial)."""

    build: Callable[[Path], tuple[Path, list[str]]]  # folder -> (store, arguments)
    replace: bool = False  # replaces what is committed: whole again after the next writable open
    spread: bool = True  # several units committed along the run (not one at its very end)


def _ingest(tmp: Path) -> tuple[Path, list[str]]:
    store = tmp / "s.zarr"
    small_store(store)
    bags = [
        write_recording(tmp / f"r{i}.bag", as_units(depth_metres(60, seed=i), 0.001), intrinsics=K) for i in range(3)
    ]
    return store, ["ingest", "realsense", str(store), *map(str, bags)]


def _label_import(tmp: Path) -> tuple[Path, list[str]]:
    store = tmp / "s.zarr"
    st = create_store(store, height=135, width=240)
    for i in range(3):
        add_sequence(st, f"seq{i}", 12, seed=i)
    path = export_coco(open_store(store), tmp / "coco")
    doc = json.loads(path.read_text())
    for ann in doc["annotations"]:  # every mask one pixel shifted: new labels for every frame
        ann["segmentation"] = [[float(40 + ann["id"] % 7), 10.0, 60.0, 10.0, 60.0, 90.0, 40.0, 90.0]]
    path.write_text(json.dumps(doc))
    return store, ["label", "import", str(store), str(path)]


def _encode(tmp: Path) -> tuple[Path, list[str]]:
    store = tmp / "s.zarr"
    st = create_store(store, height=135, width=240)
    for i in range(3):
        add_sequence(st, f"seq{i}", 8, seed=i)
    ckpt = sevae_checkpoint(tmp / "se.pt")
    return store, ["encode", str(store), "--checkpoint", str(ckpt), "--batch", "8"]


def _episodes_build(tmp: Path) -> tuple[Path, list[str]]:
    """Episode shards as `episodes collect` writes them (flown here without rendering: fast)."""
    store = tmp / "e.zarr"
    st = create_store(store, height=54, width=96)
    rng = np.random.default_rng(0)
    for w in range(2):
        write_episodes(st, w, [40, 45, 50], horizon=15, rng=rng)
    return store, ["episodes", "build", str(store), "--flip", "--balance", "0.3"]


def _ingest_replace(tmp: Path) -> tuple[Path, list[str]]:
    """Recordings already in the store, ingested again with other options: every shard replaced."""
    store, args = _ingest(tmp)
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    return store, [*args, "--replace", "--every", "2"]


def _episodes_rebuild(tmp: Path) -> tuple[Path, list[str]]:
    """A datapoint set already built, rebuilt with other options."""
    store, args = _episodes_build(tmp)
    build_datapoints(open_store(store, "a"), horizon=10)
    return store, args


OPS = {
    "ingest": Op(_ingest),
    "ingest --replace": Op(_ingest_replace, replace=True),
    "episodes rebuild": Op(_episodes_rebuild, replace=True, spread=False),
    "label import": Op(_label_import),
    "encode": Op(_encode),
    "episodes build": Op(_episodes_build),
}


@dataclass
class Prepared:
    store: Path
    args: list[str]
    before: dict[str, dict[str, str]]
    after: dict[str, dict[str, str]]
    seconds: float
    replace: bool


@pytest.fixture(scope="module")
def prepared(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], Prepared]:
    """Per command: its template store, the state before and after an uninterrupted run, how long it took."""
    cache: dict[str, Prepared] = {}

    def get(name: str) -> Prepared:
        if name not in cache:
            tmp = tmp_path_factory.mktemp(name.replace(" ", "-"))
            store, args = OPS[name].build(tmp)
            before = state(store)
            done = tmp / "done"
            shutil.copytree(store, done)
            t0 = time.perf_counter()
            code = run_killed([done.as_posix() if a == str(store) else a for a in args], None)
            seconds = time.perf_counter() - t0
            assert code == 0, f"{name}: the uninterrupted run failed ({code})"
            after = state(done)
            assert after != before, f"{name}: the uninterrupted run changed nothing"
            cache[name] = Prepared(store, args, before, after, seconds, OPS[name].replace)
        return cache[name]

    return get


def trial(p: Prepared, tmp: Path, rng: random.Random, at: float | None = None) -> str:
    """One kill at `at` seconds (a random point of the run by default); returns what the
    store held afterwards (for the message)."""
    store = tmp / p.store.name
    shutil.copytree(p.store, store)
    args = [str(store) if a == str(p.store) else a for a in p.args]
    at = rng.uniform(0.0, p.seconds) if at is None else at
    code = run_killed(args, at)
    where = f"killed at {at:.2f} s of {p.seconds:.2f} s"
    assert code in (None, 0), f"{where}: exit code {code}"
    if p.replace:  # the guarantee: a replaced unit is back after the next writable open
        open_store(store, "a")
    got = state(store)
    open_store(store)  # still a readable store
    for root in ROOTS:
        for sid, digest in got[root].items():
            assert digest in (p.before[root].get(sid), p.after[root].get(sid)), f"{where}: {root}/{sid} is torn"
        lost = set(p.before[root]) - set(got[root])
        assert not lost, f"{where}: {root} lost {sorted(lost)}"
    # the same command again completes the job, whatever the kill left in .staging
    assert run_killed(args, None) == 0, f"{where}: the rerun failed"
    assert state(store) == p.after, f"{where}: the rerun did not reach the uninterrupted result"
    n_new = sum(got[r].get(s) == p.after[r].get(s) != p.before[r].get(s) for r in ROOTS for s in got[r])
    return f"{where}: {n_new} unit(s) committed"


@pytest.mark.parametrize("name", sorted(OPS))
def test_kill_at_a_random_point(tmp_path: Path, prepared: Callable[[str], Prepared], name: str) -> None:
    trial(prepared(name), tmp_path, random.Random(f"{name}-default"))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(OPS))
def test_kill_twenty_times(tmp_path: Path, prepared: Callable[[str], Prepared], name: str) -> None:
    p = prepared(name)
    rng = random.Random(f"{name}-slow")
    # one kill at a random point of each twentieth of 1.2x the uninterrupted run's time: the
    # run's every phase is hit, and the last kills land at or past its final commit even when a
    # killed run starts a little slower than the timed one (the commit of a single unit, as in
    # `episodes build`, comes in the run's last milliseconds)
    outcomes = []
    for i in range(20):
        at = (i + rng.random()) / 20 * 1.2 * p.seconds
        outcomes.append(trial(p, tmp_path / f"t{i}", rng, at))
    committed = {int(o.split(": ")[1].split()[0]) for o in outcomes}
    if OPS[name].spread:
        assert len(committed) > 1, outcomes  # the kills landed before and after commits
