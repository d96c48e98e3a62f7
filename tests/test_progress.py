"""Every long command shows one bar with a total, and the bar ends at its total."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner, Result

from cli.main import app
from depthkit.store import create_store
from depthkit.store.store import Store
from tests.data.conftest import add_sequence

runner = CliRunner()


@pytest.fixture(autouse=True)
def bars_on(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DEPTHKIT_QUIET", "0")


def bars(r: Result) -> dict[str, tuple[int, str]]:
    """Description -> (count, total) of each bar's last picture on stderr (rich off a terminal draws it once)."""
    out = {}
    for line in r.stderr.splitlines():
        found = re.match(r"^(\S+(?: \S+)*?) +[━╸╺ ]*? *(\d+)/(\d+|\?)\b", line)
        if found:
            out[found.group(1)] = (int(found.group(2)), found.group(3))
    return out


def assert_one_full_bar(r: Result, description: str) -> None:
    assert r.exit_code == 0, r.output
    got = bars(r)
    assert list(got) == [description], r.stderr
    count, total = got[description]
    assert total != "?" and count == int(total) > 0, r.stderr


def small_store(path: Path) -> Store:
    """One real recording and two simulated sequences, 3 frames each."""
    store = create_store(path, height=36, width=48)
    add_sequence(store, "real", 3, kind="realsense")
    for i in range(2):
        add_sequence(store, f"sim{i}", 3, kind="sim", seed=i)
    return store


def test_label_auto_with_proposals_counts_every_shard(tmp_path: Path) -> None:
    store = small_store(tmp_path / "s.zarr")
    r = runner.invoke(app, ["label", "auto", store.path, "--propose"])
    assert_one_full_bar(r, "label auto")  # the simulated shards, not searched, count too
    assert bars(r)["label auto"] == (6, "6")


def test_split_has_one_bar_and_a_refusal_stands_alone(tmp_path: Path) -> None:
    store = small_store(tmp_path / "s.zarr")
    assert_one_full_bar(runner.invoke(app, ["split", store.path, "--val", "0.4"]), "split")
    assert_one_full_bar(runner.invoke(app, ["split", store.path, "--by", "frame", "--replace"]), "split")
    r = runner.invoke(app, ["split", store.path])
    assert r.exit_code == 2 and r.stderr.splitlines() == [r.stderr.strip()] and "--replace" in r.stderr, r.stderr


def test_encode_draws_one_bar_over_every_frame(tmp_path: Path) -> None:
    from tests.reliability.helpers import sevae_checkpoint

    store = small_store(tmp_path / "s.zarr")
    checkpoint = sevae_checkpoint(tmp_path / "se.pt")
    r = runner.invoke(app, ["encode", store.path, "--checkpoint", str(checkpoint), "--precision", "fp32"])
    assert_one_full_bar(r, "encode")
    assert bars(r)["encode"] == (9, "9")
    assert r.stdout.count("\n") == 1 and "9 frames in 3 shards" in r.stdout, r.stdout


def test_view_knows_its_total_for_frames_and_episodes(tmp_path: Path) -> None:
    pytest.importorskip("rerun", reason="depthkit view needs the extra depthkit[view] (rerun-sdk)")
    import numpy as np

    from tests.episodes.helpers import write_episodes

    store = small_store(tmp_path / "s.zarr")
    r = runner.invoke(app, ["view", store.path, "--out", str(tmp_path / "v.rrd"), "--frames", "1:"])
    assert_one_full_bar(r, "view")
    assert bars(r)["view"] == (6, "6")
    write_episodes(store, 0, [4, 3], horizon=2, rng=np.random.default_rng(0))
    r = runner.invoke(app, ["view", store.path, "--out", str(tmp_path / "e.rrd"), "--episodes", "all"])
    assert_one_full_bar(r, "view")
    assert bars(r)["view"] == (7, "7")
