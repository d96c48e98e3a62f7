"""Older stores upgrade to the current format with the same pixels: format 1 (frames
without checksums) through 2, format 2 (no digests) to 3."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr
from zarr.codecs import ZstdCodec

from depthkit.errors import StoreVersionError
from depthkit.store import VERSION, create_store, open_store
from depthkit.store import writer as writer_module
from depthkit.store.blocks import checksummed, fast_layout
from depthkit.store.check import check_store
from depthkit.store.migrate import migrate, store_version
from tests.conftest import tree_digest
from tests.store.test_store import write_shard


def make_v1_store(path: Path, rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch) -> dict[str, dict]:
    """A store as format 1 wrote it: the same writer with format 1's codec chains
    (frames: zstd level 1 alone; other arrays: zarr's default) and ``version: 1``."""
    with monkeypatch.context() as m:
        m.setattr(writer_module, "FRAME_CODEC", ZstdCodec(level=1))
        m.setattr(writer_module, "CHECKSUMMED", "auto")
        store = create_store(path, height=20, width=28)
        data = {"a": write_shard(store, "a", 70, rng), "b": write_shard(store, "b", 3, rng, color=False)}
        ep = write_shard(store, "ep", 5, rng, color=False, root="episodes")
        data["ep"] = ep
    strip_digests(path)
    g = zarr.open_group(str(path), mode="r+")
    g.attrs["depthkit"] = dict(g.attrs["depthkit"]) | {"version": 1}
    return data


def strip_digests(path: Path) -> None:
    """Every shard's attributes as formats before 3 wrote them: without digests."""
    for root in ("shards", "episodes"):
        if not (path / root).is_dir():
            continue
        for sid, g in zarr.open_group(str(path / root), mode="r").groups():
            attrs = dict(g.attrs["depthkit"])
            attrs.pop("digests", None)
            zarr.open_group(str(path / root / sid), mode="r+").attrs["depthkit"] = attrs


def test_v1_store_is_refused_then_migrated(tmp_path: Path, rng, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "v1.zarr"
    make_v1_store(path, rng, monkeypatch)
    raw = zarr.open_array(str(path / "shards" / "a" / "depth"), mode="r")
    assert not checksummed(raw) and fast_layout(raw)
    before = {sid: zarr.open_group(str(path / "shards" / sid), mode="r") for sid in ("a", "b")}
    expect = {sid: {n: np.asarray(a[...]) for n, a in g.arrays()} for sid, g in before.items()}
    expect_obj = {c: np.asarray(a[...]) for c, a in before["a"]["objects"].arrays()}  # type: ignore[union-attr]
    with pytest.raises(StoreVersionError, match="depthkit migrate"):
        open_store(path)
    assert migrate(path) == [1, 2]
    assert store_version(path) == VERSION == 3
    store = open_store(path)
    for sid in ("a", "b"):
        shard = store.shard(sid)
        for name, values in expect[sid].items():
            assert checksummed(shard.array(name)), (sid, name)
            np.testing.assert_array_equal(shard.read([name])[name], values)
    obj = store.shard("a").objects()
    for c, values in expect_obj.items():
        np.testing.assert_array_equal(obj[c], values)
    assert checksummed(store.shard("ep", "episodes").array("depth"))
    assert fast_layout(store.shard("a").array("depth"))
    assert store.stale_staging() == [] and store.parked() == []
    report = check_store(path, deep=True)
    assert report.ok, report.table()
    digest = tree_digest(path)
    assert migrate(path) == [] and tree_digest(path) == digest


def test_interrupted_migration_is_resumed(tmp_path: Path, rng, monkeypatch: pytest.MonkeyPatch) -> None:
    from depthkit.store import migrate as migrate_module

    path = tmp_path / "v1.zarr"
    make_v1_store(path, rng, monkeypatch)
    calls = []
    real = migrate_module._checksum_shard

    def dies_on_second(store, root, sid):  # type: ignore[no-untyped-def]
        calls.append(sid)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(store, root, sid)

    monkeypatch.setattr(migrate_module, "_checksum_shard", dies_on_second)
    with pytest.raises(KeyboardInterrupt):
        migrate(path)
    assert store_version(path) == 1
    monkeypatch.setattr(migrate_module, "_checksum_shard", real)
    assert migrate(path) == [1, 2]
    report = check_store(path, deep=True)
    assert report.ok and [r.path for r in report.rows] == ["shards/a", "shards/b", "episodes/ep"], report.table()


def test_cli_refuses_then_migrates(tmp_path: Path, rng, monkeypatch: pytest.MonkeyPatch) -> None:
    from typer.testing import CliRunner

    from cli.main import app

    runner = CliRunner()
    path = tmp_path / "v1.zarr"
    make_v1_store(path, rng, monkeypatch)
    r = runner.invoke(app, ["info", str(path)])
    assert r.exit_code == 2 and f"run 'depthkit migrate {path}'" in r.output and len(r.output.splitlines()) == 1
    r = runner.invoke(app, ["migrate", str(path)])
    assert r.exit_code == 0 and "migrated from version 1" in r.output
    r = runner.invoke(app, ["check", str(path), "--deep"])
    assert r.exit_code == 0, r.output


def make_v2_store(path: Path, rng: np.random.Generator) -> dict[str, dict[str, list[str]]]:
    """A store as format 2 wrote it (no digests, ``version: 2``); returns the digests format 3 records."""
    store = create_store(path, height=20, width=28)
    write_shard(store, "a", 70, rng)
    write_shard(store, "b", 3, rng, color=False)
    write_shard(store, "ep", 5, rng, color=False, root="episodes")
    opened = open_store(path)
    digests = {sid: opened.shard(sid).digests for sid in ("a", "b")} | {"ep": opened.shard("ep", "episodes").digests}
    strip_digests(path)
    g = zarr.open_group(str(path), mode="r+")
    g.attrs["depthkit"] = dict(g.attrs["depthkit"]) | {"version": 2}
    return digests


def _data_files(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in path.rglob("*") if p.is_file() and p.name != "zarr.json"}


def test_v2_store_is_refused_then_migrated_by_recording_digests(tmp_path: Path, rng) -> None:
    path = tmp_path / "v2.zarr"
    expected = make_v2_store(path, rng)
    files = _data_files(path)
    with pytest.raises(StoreVersionError, match=f"run 'depthkit migrate {path}'"):
        open_store(path)
    assert migrate(path) == [2]
    assert store_version(path) == VERSION == 3
    store = open_store(path)
    assert {sid: store.shard(sid).digests for sid in ("a", "b")} == {k: expected[k] for k in ("a", "b")}
    assert store.shard("ep", "episodes").digests == expected["ep"]
    assert _data_files(path) == files  # only the attributes changed
    assert store.stale_staging() == [] and store.parked() == []
    report = check_store(path, deep=True)
    assert report.ok, report.table()
    digest = tree_digest(path)
    assert migrate(path) == [] and tree_digest(path) == digest


def test_files_swapped_after_migration_are_found(tmp_path: Path, rng) -> None:
    path = tmp_path / "v2.zarr"
    make_v2_store(path, rng)
    migrate(path)
    a, b = (path / "shards" / sid / "valid" / "c" / "0" / "0" / "0" for sid in ("a", "b"))
    a.rename(a.with_name("x"))
    b.rename(a)
    a.with_name("x").rename(b)
    rows = {r.path: r.problems for r in check_store(path).rows}
    assert rows["shards/a"] == [
        "valid: frames 0-63 are not this array's data (digest mismatch: file swapped, replaced or missing)"
    ]
    assert rows["shards/b"] == [
        "valid: frames 0-2 are not this array's data (digest mismatch: file swapped, replaced or missing)"
    ]
