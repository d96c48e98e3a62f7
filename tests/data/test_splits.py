from __future__ import annotations

import pytest

from depthkit.data import load_split, make_split, split_table
from depthkit.data.errors import DataError
from depthkit.data.splits import split_warnings
from depthkit.store import open_store
from tests.data.conftest import add_sequence


def sides(store, split):
    return {side: {sid for sid, _ in split.frames(store, side)} for side in ("train", "val")}


def test_split_is_deterministic_sequence_disjoint_and_near_ratio(split_store) -> None:
    a = make_split(split_store, name="a", val=0.2, seed=3)
    b = make_split(split_store, name="b", val=0.2, seed=3)
    assert a.sequences == b.sequences
    s = sides(split_store, a)
    assert not (s["train"] & s["val"]) and s["val"] and len(s["train"] | s["val"]) == 10
    rows = split_table(split_store, a)
    total_val = sum(r["val"] for r in rows)
    total = sum(r["train"] + r["val"] for r in rows)
    assert abs(total_val / total - 0.2) < 0.08
    assert {r["kind"] for r in rows} == {"sim", "realsense"}
    for r in rows:  # balanced per kind too, as sequence sizes allow
        assert r["val"] > 0 and abs(r["off_target"]) < 0.15


def test_split_is_kept_in_store_and_stable_when_shards_are_added(split_store) -> None:
    first = make_split(split_store, name="default", val=0.2, seed=0)
    before = sides(split_store, first)
    for i in range(10, 20):
        add_sequence(split_store, f"seq{i}", 5, seed=i)
    reopened = open_store(split_store.path)
    again = load_split(reopened, "default")
    after = sides(reopened, again)
    assert before["train"] <= after["train"] and before["val"] <= after["val"]
    new = {f"seq{i}" for i in range(10, 20)}
    assert new <= (after["train"] | after["val"])  # new ones assigned by hash


def test_frame_split_and_errors(split_store) -> None:
    fs = make_split(split_store, name="frames", by="frame", val=0.25)
    train = {(s, int(f)) for s, fr in fs.frames(split_store, "train") for f in fr}
    val = {(s, int(f)) for s, fr in fs.frames(split_store, "val") for f in fr}
    assert not train & val and len(train) + len(val) == sum(20 + 7 * i for i in range(10))
    with pytest.raises(DataError, match="--val"):
        make_split(split_store, val=1.5)
    with pytest.raises(DataError, match="no split 'nope'"):
        load_split(split_store, "nope")


def test_cli_split_and_export(split_store, tmp_path) -> None:
    from typer.testing import CliRunner

    from cli.main import app

    runner = CliRunner()
    r = runner.invoke(app, ["split", split_store.path, "--val", "0.2"])
    assert r.exit_code == 0, r.output
    assert "realsense" in r.output and "sim" in r.output
    r = runner.invoke(app, ["export", split_store.path, str(tmp_path / "t.h5"), "--side", "train"])
    assert r.exit_code == 0 and (tmp_path / "t.h5").is_file()
    r = runner.invoke(app, ["export", split_store.path, str(tmp_path / "u.h5"), "--split", "nope"])
    assert r.exit_code == 2 and "no split" in r.output
    r = runner.invoke(app, ["split", split_store.path, "--by", "scene"])
    assert r.exit_code == 2


def test_a_split_of_an_existing_name_is_refused_without_replace(split_store) -> None:
    from typer.testing import CliRunner

    from cli.main import app

    first = make_split(split_store, name="default", val=0.2, seed=0)
    with pytest.raises(DataError, match="--replace"):
        make_split(split_store, name="default", val=0.5, seed=1)
    assert load_split(split_store, "default").sequences == first.sequences
    r = CliRunner().invoke(app, ["split", split_store.path, "--val", "0.5", "--seed", "1"])
    assert r.exit_code == 2 and r.output.count("\n") == 1 and "--replace" in r.output, r.output
    kept = load_split(open_store(split_store.path), "default")
    assert kept.val == 0.2 and kept.sequences == first.sequences
    r = CliRunner().invoke(app, ["split", split_store.path, "--val", "0.5", "--seed", "1", "--replace"])
    assert r.exit_code == 0, r.output
    assert load_split(open_store(split_store.path), "default").val == 0.5


def test_a_kind_without_validation_frames_is_warned_about(tmp_path) -> None:
    from typer.testing import CliRunner

    from cli.main import app
    from depthkit.store import create_store

    store = create_store(tmp_path / "s.zarr", height=36, width=48)
    for i in range(8):
        add_sequence(store, f"real{i}", 10, kind="realsense", seed=i)
    for i in range(2):  # two sim sequences are too few for 20 %: both go to train
        add_sequence(store, f"sim{i}", 10, kind="sim", seed=10 + i)
    r = CliRunner().invoke(app, ["split", store.path, "--val", "0.2"])
    assert r.exit_code == 0, r.output
    warnings = [line for line in r.stderr.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1, r.stderr
    assert "'sim'" in warnings[0] and "no validation frames" in warnings[0] and "--val" in warnings[0]
    assert "warning" not in r.stdout
    sp = load_split(open_store(store.path), "default")
    assert not split_warnings(sp, [row for row in split_table(store, sp) if row["kind"] == "realsense"])
