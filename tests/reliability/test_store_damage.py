"""The damage corpus: files of a store swapped, deleted or garbled, and shard attributes that
disagree with their arrays.

Each case is a damage done to a copy of one small store and, per command, the exit code and
the fragment its output must hold: readers (info, preview, export, view) print one line and
exit 2, ``check`` lists the problem and exits 1. No command changes the damaged store.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from depthkit.data import make_split
from depthkit.errors import StoreError
from depthkit.store import create_store, open_store
from tests.conftest import tree_digest
from tests.reliability.helpers import error_line
from tests.store.test_store import write_shard

runner = CliRunner()
Damage = Callable[[Path], None]
NOT_ITS = "are not this array's data"


def _block(store: Path, shard: str, name: str) -> Path:
    return store / "shards" / shard / name / "c" / "0" / "0" / "0"


def _swap(a: Path, b: Path) -> None:
    tmp = a.with_name(a.name + ".swap")
    a.rename(tmp)
    b.rename(a)
    tmp.rename(b)


def _swap_files(first: str, second: str) -> Damage:
    """Swap the first zarr shard file of two arrays (``<shard>/<array>``)."""

    def damage(store: Path) -> None:
        _swap(_block(store, *first.split("/")), _block(store, *second.split("/")))

    return damage


def _swap_arrays(shard: str, first: str, second: str) -> Damage:
    def damage(store: Path) -> None:
        base = store / "shards" / shard
        _swap(base / first, base / second)

    return damage


def _delete(rel: str) -> Damage:
    return lambda store: (store / "shards" / rel).unlink()


def _garble(rel: str) -> Damage:
    return lambda store: (store / "shards" / rel / "zarr.json").write_text('{"zarr_format": 3, "node_type": ')


def _n_frames(shard: str, n: int) -> Damage:
    def damage(store: Path) -> None:
        meta = store / "shards" / shard / "zarr.json"
        doc = json.loads(meta.read_text())
        doc["attributes"]["depthkit"]["n_frames"] = n
        meta.write_text(json.dumps(doc))

    return damage


def _cmd(*args: str) -> Callable[[Path, Path], list[str]]:
    """A command line; ``{store}`` and ``{out}`` stand for the store and a fresh output folder."""
    return lambda store, out: [a.format(store=store, out=out) for a in args]


CHECK = ("check", _cmd("check", "{store}"), 1)
DEEP = ("check --deep", _cmd("check", "{store}", "--deep"), 1)
INFO = ("info", _cmd("info", "{store}"), 2)
PREVIEW = ("preview", _cmd("preview", "{store}", "{out}/p.png", "--n", "16"), 2)
EXPORT = ("export", _cmd("export", "{store}", "{out}/train.h5"), 2)  # the train side: shard a
VIEW = ("view", _cmd("view", "{store}", "--out", "{out}/v.rrd", "--shards", "a"), 2)

# name -> (damage, [(command, fragment)]); shard a (8 frames) is the split's train side, b its val side
CASES: dict[str, tuple[Damage, list[tuple[tuple[str, Callable[[Path, Path], list[str]], int], str]]]] = {
    "depth swapped between shards": (
        _swap_files("a/depth", "b/depth"),
        [
            (CHECK, f"depth: frames 0-7 {NOT_ITS}"),
            (DEEP, f"depth: frames 0-7 {NOT_ITS}"),
            (EXPORT, f"shards/a/depth: frames 0-7 {NOT_ITS}"),
            (VIEW, f"shards/a/depth: frames 0-7 {NOT_ITS}"),
        ],
    ),
    "depth swapped with instances": (
        _swap_files("a/depth", "a/instances"),
        [
            (CHECK, f"instances: frames 0-7 {NOT_ITS}"),
            (DEEP, f"depth: frames 0-7 {NOT_ITS}"),
            (EXPORT, f"shards/a/depth: frames 0-7 {NOT_ITS}"),
            (PREVIEW, f"/depth: frames 0-7 {NOT_ITS}"),
        ],
    ),
    "valid swapped with instances": (
        _swap_files("a/valid", "a/instances"),
        [(CHECK, f"valid: frames 0-7 {NOT_ITS}"), (DEEP, f"instances: frames 0-7 {NOT_ITS}")],
    ),
    "objects file deleted": (
        _delete("a/objects/frame/c/0"),
        [
            (CHECK, f"objects/frame: chunk(s) 0 {NOT_ITS}"),
            (EXPORT, f"shards/a/objects/frame: chunk(s) 0 {NOT_ITS}"),
            (VIEW, f"shards/a/objects/frame: chunk(s) 0 {NOT_ITS}"),
        ],
    ),
    "depth file deleted": (
        _delete("a/depth/c/0/0/0"),
        [(CHECK, f"depth: frames 0-7 {NOT_ITS}"), (EXPORT, f"shards/a/depth: frames 0-7 {NOT_ITS}")],
    ),
    "array zarr.json not json": (
        _garble("a/depth"),
        [(INFO, "shards/a/depth/zarr.json: not valid zarr metadata"), (CHECK, "depth/zarr.json: not valid zarr")],
    ),
    "objects column zarr.json not json": (
        _garble("a/objects/thin"),
        [(INFO, "shards/a/objects/thin/zarr.json: not valid zarr metadata"), (CHECK, "thin/zarr.json: not valid")],
    ),
    "shard zarr.json not json": (
        _garble("b"),
        [(INFO, "shards/b/zarr.json: not valid zarr metadata"), (CHECK, "zarr.json: not valid zarr metadata")],
    ),
    "n_frames beyond the arrays": (
        _n_frames("a", 12),
        [
            (PREVIEW, "shards/a: depth has shape (8, 24, 32), expected (12, 24, 32)"),
            (EXPORT, "shards/a: depth has shape (8, 24, 32), expected (12, 24, 32)"),
            (VIEW, "shards/a: timestamp_ns has shape (8,), expected (12,)"),
        ],
    ),
    "n_frames short of the arrays": (
        _n_frames("a", 4),
        [(EXPORT, "shards/a: depth has shape (8, 24, 32), expected (4, 24, 32)")],
    ),
    "depth and valid arrays swapped": (
        _swap_arrays("a", "depth", "valid"),
        [
            (PREVIEW, "shards/a: depth is bool, expected uint16"),
            (EXPORT, "shards/a: depth is bool, expected uint16"),
            (VIEW, "shards/a: depth is bool, expected uint16"),
        ],
    ),
}
RUNS = [(name, i) for name, (_, commands) in CASES.items() for i in range(len(commands))]


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("damage") / "s.zarr"
    store = create_store(path, height=24, width=32)
    rng = np.random.default_rng(7)
    write_shard(store, "a", 8, rng)
    write_shard(store, "b", 8, rng)
    make_split(open_store(path, "a"), name="default", val=0.5, seed=0)
    assert open_store(path).group["splits/default"].attrs["depthkit"]["sequences"]["a"] == "train"
    return path


@pytest.mark.parametrize(("name", "i"), RUNS, ids=[f"{n} - {CASES[n][1][i][0][0]}" for n, i in RUNS])
def test_damage_is_named_and_the_store_left_as_it_was(tmp_path: Path, template: Path, name: str, i: int) -> None:
    damage, commands = CASES[name]
    (label, command, code), fragment = commands[i]
    store = tmp_path / "s.zarr"
    shutil.copytree(template, store)
    damage(store)
    out = tmp_path / "out"
    out.mkdir()
    before = tree_digest(store)
    r = runner.invoke(app, command(store, out))
    if code == 2:
        line = error_line(r)
        assert fragment in line and str(store) in line, line
    else:
        assert r.exit_code == code, r.output
        assert fragment in r.output and "Traceback" not in r.output, r.output
    assert tree_digest(store) == before
    assert not any(out.iterdir()), label  # nothing written from damaged data


def test_loader_refuses_a_shard_whose_n_frames_disagree(tmp_path: Path, template: Path) -> None:
    pytest.importorskip("torch")
    from depthkit.data import StoreDataset

    store = tmp_path / "s.zarr"
    shutil.copytree(template, store)
    _n_frames("a", 12)(store)
    ds = StoreDataset(store, split=None)
    with pytest.raises(StoreError, match=r"shards/a: depth has shape \(8, 24, 32\), expected \(12, 24, 32\)"):
        ds[0]
