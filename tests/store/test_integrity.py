"""Damaged bytes are an error naming shard, array and frame, never wrong pixels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr
from typer.testing import CliRunner

from cli.main import app
from depthkit.errors import CorruptDataError, StoreError
from depthkit.store import create_store, open_store
from depthkit.store.blocks import checksummed, read_encoded_block
from depthkit.store.check import check_store
from depthkit.store.digests import block_digests, place, shard_digests
from tests.store.test_store import write_shard

runner = CliRunner()
PER = 64


def _shard_file(store_path: Path, shard: str, name: str, block: int = 0) -> Path:
    arr = zarr.open_array(str(store_path / "shards" / shard / name), mode="r")
    return store_path / "shards" / shard / name / "c" / str(block) / "/".join(["0"] * (arr.ndim - 1))


def _index(path: Path) -> np.ndarray:
    raw = path.read_bytes()
    return np.frombuffer(raw[-(16 * PER + 4) : -4], dtype="<u8").reshape(PER, 2).copy()


def _flip(path: Path, offset: int, mask: int = 0x10) -> None:
    raw = bytearray(path.read_bytes())
    raw[offset] ^= mask
    path.write_bytes(bytes(raw))


def reseal(store_path: Path, shard: str, root: str = "shards") -> None:
    """Record shard `shard`'s digests anew, as a writer committing its arrays as they are now would."""
    group = zarr.open_group(str(store_path / root / shard), mode="r+")
    group.attrs["depthkit"] = dict(group.attrs["depthkit"]) | {"digests": shard_digests(group, root, shard)}


def _swap(a: Path, b: Path) -> None:
    tmp = a.with_name(a.name + ".swap")
    a.rename(tmp)
    b.rename(a)
    tmp.rename(b)


@pytest.fixture
def store_path(tmp_path: Path, rng) -> Path:
    path = tmp_path / "s.zarr"
    store = create_store(path, height=24, width=32)
    write_shard(store, "rec", 70, rng)
    return path


def test_every_array_is_checksummed(store_path: Path) -> None:
    shard = open_store(store_path).shard("rec")
    for name in ("depth", "valid", "instances", "color", "timestamp_ns"):
        assert checksummed(shard.array(name)), name
    table = zarr.open_group(str(store_path / "shards" / "rec" / "objects"), mode="r")
    assert all(checksummed(a) for _, a in table.arrays())


@pytest.mark.parametrize("frame", [0, 5, 63])
def test_flipped_byte_names_shard_array_and_frame_on_every_read_path(store_path: Path, frame: int) -> None:
    path = _shard_file(store_path, "rec", "depth")
    offset, nbytes = _index(path)[frame]
    _flip(path, int(offset + nbytes // 2))
    shard = open_store(store_path).shard("rec")
    where = f"{store_path}/shards/rec/depth: frame {frame} is damaged"
    with pytest.raises(CorruptDataError, match=where):  # zarr path
        shard.read(["depth"])
    with pytest.raises(CorruptDataError, match=where):  # fast block reader
        shard.read_block(["depth"], 0)
    block = shard.read_encoded_block(["depth"], 0)["depth"]
    if frame:
        block.decode(frame - 1)  # its neighbours are intact
    with pytest.raises(CorruptDataError, match=where):
        block.decode(frame)
    shard.read(["valid", "instances", "color"])  # other arrays are untouched
    with pytest.raises(ValueError, match="checksum"):  # any zarr reader notices too
        zarr.open_array(str(store_path / "shards" / "rec" / "depth"), mode="r")[frame]


def test_swapped_index_entries_are_caught_by_the_index_crc(store_path: Path) -> None:
    path = _shard_file(store_path, "rec", "instances")
    raw = bytearray(path.read_bytes())
    start = len(raw) - (16 * PER + 4)
    raw[start : start + 16], raw[start + 16 : start + 32] = raw[start + 16 : start + 32], raw[start : start + 16]
    path.write_bytes(bytes(raw))
    shard = open_store(store_path).shard("rec")
    with pytest.raises(CorruptDataError, match=r"shards/rec/instances: frame 0-63 is damaged \(shard index CRC32C"):
        shard.read_encoded_block(["instances"], 0)
    with pytest.raises(CorruptDataError, match="shards/rec/instances: frame"):
        shard.read(["instances"], 0, 10)
    assert shard.read(["instances"], 64, 70)["instances"].shape == (6, 24, 32)  # the next block is fine


def test_truncated_shard_file(store_path: Path) -> None:
    path = _shard_file(store_path, "rec", "valid", block=1)
    path.write_bytes(path.read_bytes()[:100])
    shard = open_store(store_path).shard("rec")
    with pytest.raises(CorruptDataError, match="shards/rec/valid: frame 64-69 is damaged"):
        read_encoded_block(shard.array("valid"), 1, shard.where("valid"))


def test_damaged_objects_table_and_timestamps(store_path: Path) -> None:
    for rel in ("objects/width_m/c/0", "timestamp_ns/c/0"):
        _flip(store_path / "shards" / "rec" / rel, 3)
    shard = open_store(store_path).shard("rec")
    with pytest.raises(CorruptDataError, match="shards/rec/objects/width_m: frame"):
        shard.objects()
    with pytest.raises(CorruptDataError, match="shards/rec/timestamp_ns: frame"):
        shard.read(["timestamp_ns"])


def test_cli_prints_one_line_and_exits_2(store_path: Path, tmp_path: Path) -> None:
    path = _shard_file(store_path, "rec", "depth")
    offset, nbytes = _index(path)[0]
    _flip(path, int(offset + nbytes // 3))
    r = runner.invoke(app, ["preview", str(store_path), str(tmp_path / "p.png"), "--n", "4"])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "shards/rec/depth: frame 0 is damaged" in lines[0]
    assert not (tmp_path / "p.png").exists()


def test_loader_error_says_which_frame(store_path: Path) -> None:
    pytest.importorskip("torch")
    from depthkit.data import StoreDataset, make_loader

    path = _shard_file(store_path, "rec", "depth", block=1)
    offset, nbytes = _index(path)[3]
    _flip(path, int(offset + nbytes // 2))
    ds = StoreDataset(store_path, split=None)
    ds[0]
    with pytest.raises(CorruptDataError, match="shards/rec/depth: frame 67 is damaged"):
        ds[67]
    loader = make_loader(ds, batch_size=16, workers=1, backend="thread", shuffle=False)
    with pytest.raises(CorruptDataError, match="frame 67"):
        for _ in loader:
            pass


def test_loader_worker_processes_report_the_frame_in_one_line(store_path: Path) -> None:
    pytest.importorskip("torch")
    from depthkit.data import StoreDataset, make_loader

    path = _shard_file(store_path, "rec", "depth", block=1)
    offset, nbytes = _index(path)[3]
    _flip(path, int(offset + nbytes // 2))
    loader = make_loader(StoreDataset(store_path, split=None), batch_size=16, workers=1, shuffle=False)
    with pytest.raises(CorruptDataError) as info:
        for _ in loader:
            pass
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{store_path}/shards/rec/depth: frame 67 is damaged")


# -- digests: every file bound to its shard, array and block ------------------------------------
@pytest.fixture
def two_shards(tmp_path: Path, rng) -> Path:
    path = tmp_path / "two.zarr"
    store = create_store(path, height=24, width=32)
    write_shard(store, "a", 70, rng)
    write_shard(store, "b", 70, rng)
    return path


def test_commit_records_a_digest_for_every_block_of_every_array(two_shards: Path) -> None:
    shard = open_store(two_shards).shard("a")
    assert sorted(shard.digests) == shard.stored_arrays()
    assert {"depth", "valid", "instances", "color", "timestamp_ns", "objects/label"} <= set(shard.digests)
    assert len(shard.digests["depth"]) == 2 and len(shard.digests["timestamp_ns"]) == 1  # 70 frames: 2 zarr shards
    group = zarr.open_group(str(two_shards / "shards" / "a"), mode="r")
    assert shard_digests(group, "shards", "a") == shard.digests  # what check recomputes from the indexes
    depth = group["depth"]
    assert isinstance(depth, zarr.Array)
    assert block_digests(depth, place("shards", "b", "depth")) != shard.digests["depth"]  # bound to the shard
    assert block_digests(depth, place("shards", "a", "valid")) != shard.digests["depth"]  # and to the array


@pytest.mark.parametrize(
    ("first", "second"),
    [("a/depth", "b/depth"), ("a/depth", "a/instances"), ("a/valid", "a/instances")],
    ids=["depth between shards", "depth with instances", "valid with instances"],
)
def test_swapped_files_are_named_by_every_read_path(two_shards: Path, first: str, second: str) -> None:
    base = two_shards / "shards"
    _swap(base / first / "c" / "0" / "0" / "0", base / second / "c" / "0" / "0" / "0")
    shard = open_store(two_shards).shard("a")
    name = first.split("/")[1]
    where = f"{two_shards}/shards/a/{name}: frames 0-63 are not this array's data"
    with pytest.raises(CorruptDataError, match=f"{two_shards}/shards/a/{name}: frame"):  # bool bytes: no uint16
        shard.read([name])
    with pytest.raises(CorruptDataError, match=where):
        shard.read_block([name], 0)
    with pytest.raises(CorruptDataError, match=where):
        open_store(two_shards).shard("a").read_encoded_block([name], 0)
    shard.read_block([name], 1)  # the other zarr shard is its own
    report = check_store(two_shards)
    assert not report.ok and f"{name}: frames 0-63 are not this array's data" in report.table()


def test_a_deleted_frame_file_is_damage_not_zeros(two_shards: Path) -> None:
    (two_shards / "shards" / "a" / "instances" / "c" / "1" / "0" / "0").unlink()
    shard = open_store(two_shards).shard("a")
    with pytest.raises(CorruptDataError, match="shards/a/instances: frames 64-69 are not this array's data"):
        shard.read(["instances"], 60, 70)
    with pytest.raises(CorruptDataError, match="shards/a/instances: frames 64-69"):
        shard.read_block(["instances"], 1)
    assert shard.read(["instances"], 0, 64)["instances"].shape == (64, 24, 32)


def test_a_deleted_objects_file_or_table_is_damage(two_shards: Path) -> None:
    import shutil

    (two_shards / "shards" / "a" / "objects" / "label" / "c" / "0").unlink()
    with pytest.raises(CorruptDataError, match="shards/a/objects/label: chunk"):
        open_store(two_shards).shard("a").objects()
    shutil.rmtree(two_shards / "shards" / "b" / "objects")
    with pytest.raises(CorruptDataError, match="shards/b/objects: is missing"):
        open_store(two_shards).shard("b").objects()


def test_arrays_are_checked_against_the_attributes_before_any_read(two_shards: Path) -> None:
    import json

    meta = two_shards / "shards" / "a" / "zarr.json"
    doc = json.loads(meta.read_text())
    doc["attributes"]["depthkit"]["n_frames"] = 80
    meta.write_text(json.dumps(doc))
    base = two_shards / "shards" / "b"
    (base / "depth").rename(base / "swap")
    (base / "valid").rename(base / "depth")
    (base / "swap").rename(base / "valid")
    store = open_store(two_shards)
    with pytest.raises(StoreError, match=r"shards/a: depth has shape \(70, 24, 32\), expected \(80, 24, 32\)"):
        store.shard("a").read_block(["depth"], 0)
    with pytest.raises(StoreError, match="shards/b: depth is bool, expected uint16"):
        store.shard("b").read(["depth"], 0, 1)
    with pytest.raises(StoreError, match="shards/b: valid is uint16, expected bool"):
        store.shard("b").read_encoded_block(["valid"], 0)


def test_loader_refuses_a_swapped_file(two_shards: Path) -> None:
    pytest.importorskip("torch")
    from depthkit.data import StoreDataset

    base = two_shards / "shards"
    _swap(base / "a" / "depth" / "c" / "1" / "0" / "0", base / "b" / "depth" / "c" / "1" / "0" / "0")
    ds = StoreDataset(two_shards, split=None)
    ds[0]
    with pytest.raises(CorruptDataError, match="shards/a/depth: frames 64-69 are not this array's data"):
        ds[65]


def test_rewritten_shards_keep_matching_digests(two_shards: Path) -> None:
    from depthkit.store.staging import rewrite_shard
    from depthkit.store.writer import write_objects

    store = open_store(two_shards, "a")
    table = store.shard("a").objects()
    with rewrite_shard(store, "a", {"objects"}, "relabel") as rewrite:
        write_objects(rewrite.group, {c: v[:5] for c, v in table.items()})
    shard = open_store(two_shards).shard("a")
    assert len(shard.objects()["frame"]) == 5
    assert check_store(two_shards).ok
