"""Stores at s3:// URLs on moto's S3 server: commits without rename, killed writers, gc, rewrites."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zarr
from typer.testing import CliRunner

from cli.main import app
from depthkit.errors import ShardExistsError, StoreError
from depthkit.label.auto import label_auto
from depthkit.label.rewrite import rewrite_labels
from depthkit.store import ShardWriter, Source, Store, create_store, open_store
from depthkit.store.commit import keys_under, lease_path, mark_ready, take_lease
from depthkit.store.gc import gc_store, parse_age
from depthkit.store.summary import summarize
from tests.s3server import S3Server
from tests.store.test_store import INTR, SHA, write_shard

ROOT = Path(__file__).resolve().parents[2]
H, W = 36, 48


def _new(s3: S3Server) -> tuple[str, Store]:
    url = s3.fresh()
    return url, create_store(url, height=H, width=W, storage_options=s3.storage_options)


def _open(s3: S3Server, url: str, mode: str = "r") -> Store:
    return open_store(url, mode, s3.storage_options)  # type: ignore[arg-type]


def _opts(s3: S3Server) -> list[str]:
    return [f"--storage-option=endpoint_url={s3.endpoint}", "-S", "key=testing", "-S", "secret=testing"]


def _writer(store: Store, shard_id: str, **kw: Any) -> ShardWriter:
    return ShardWriter(
        store, shard_id, source=Source("sim", f"test://{shard_id}", SHA), sequence=shard_id, intrinsics=INTR, **kw
    )


# -- creating and opening -------------------------------------------------------------------
def test_create_and_open_a_store_at_an_s3_url(s3: S3Server) -> None:
    url, store = _new(s3)
    assert store.path == url and not store.is_local
    assert isinstance(store.group.store, zarr.storage.ObjectStore)  # obstore, not s3fs
    ro = _open(s3, url)
    assert (ro.meta.height, ro.meta.width) == (H, W) and ro.shard_ids() == []
    with pytest.raises(StoreError, match="already exists"):
        create_store(url, height=H, width=W, storage_options=s3.storage_options)
    again = create_store(url, height=99, width=99, exist_ok=True, storage_options=s3.storage_options)
    assert again.meta.height == H  # the existing store's geometry wins


def test_shards_read_back_as_from_a_local_store(s3: S3Server, tmp_path: Path) -> None:
    url, remote = _new(s3)
    local = create_store(tmp_path / "s.zarr", height=H, width=W)
    for store in (remote, local):
        write_shard(store, "rec", 70, np.random.default_rng(3))
    a, b = _open(s3, url).shard("rec"), open_store(tmp_path / "s.zarr").shard("rec")
    names = ["depth", "valid", "instances", "color", "timestamp_ns"]
    for name, arr in a.read(names).items():
        np.testing.assert_array_equal(arr, b.read(names)[name])
    for block in range(a.n_blocks):
        for name, arr in a.read_block(["depth", "instances"], block).items():
            np.testing.assert_array_equal(arr, b.read_block([name], block)[name])
    assert {k: v.tolist() for k, v in a.objects().items()} == {k: v.tolist() for k, v in b.objects().items()}
    assert {k: v for k, v in a.attrs.items() if k != "created"} == {k: v for k, v in b.attrs.items() if k != "created"}
    summary = summarize(_open(s3, url))
    assert summary["shards"] == 1 and summary["bytes_on_disk"] > 0 and summary["unfinished"] == []


# -- commit without rename --------------------------------------------------------------------
def test_readers_never_list_a_shard_before_its_marker(s3: S3Server) -> None:
    url, store = _new(s3)
    with _writer(store, "rec") as writer:
        for i in range(70):  # the first 64 frames go out while the writer still appends
            writer.append(np.full((H, W), 1.0, np.float32), timestamp_ns=i)
        writer._pool.submit(lambda: None).result()  # the background block write is done
        assert keys_under(store.group.store, "shards/rec/depth")  # data is there, under its final name
        reader = _open(s3, url)
        assert reader.shard_ids() == [] and list(reader.shards()) == []
        with pytest.raises(StoreError, match="no committed shard"):
            reader.shard("rec")
        writer.commit()
    assert _open(s3, url).shard_ids() == ["rec"]


def test_a_second_writer_of_the_same_id_loses_before_writing(s3: S3Server) -> None:
    url, store = _new(s3)
    first = _writer(store, "rec")
    first.append(np.full((H, W), 1.0, np.float32), timestamp_ns=0)
    other = _open(s3, url, "a")  # another process, say
    with pytest.raises(ShardExistsError):
        _writer(other, "rec")
    first.commit()
    assert _open(s3, url).shard("rec").n_frames == 1
    with pytest.raises(ShardExistsError):
        _writer(other, "rec")


def test_an_aborted_writer_removes_only_its_own_claim(s3: S3Server) -> None:
    url, store = _new(s3)
    write_shard(store, "kept", 3, np.random.default_rng(0))
    with pytest.raises(RuntimeError), _writer(store, "gone") as writer:
        writer.append(np.full((H, W), 1.0, np.float32), timestamp_ns=0)
        raise RuntimeError("ingest failed")
    assert keys_under(store.group.store, "shards/gone") == []
    assert _open(s3, url).shard_ids() == ["kept"]


def test_late_id_is_copied_to_its_final_name(s3: S3Server) -> None:
    url, store = _new(s3)
    with _writer(store, "provisional") as writer:
        writer.append(np.full((H, W), 2.0, np.float32), timestamp_ns=0)
        writer.set_source(Source("sim", "test://final", SHA), "final")
        writer.commit()
    ro = _open(s3, url)
    assert ro.shard_ids() == ["final"] and ro.shard("final").read(["depth"])["depth"].max() == 2000
    assert keys_under(store.group.store, "shards/provisional") == []


def test_late_id_and_late_replace_swap_the_shard(s3: S3Server) -> None:
    """As a ROS ingest does: the id and --replace are known only once the recording was hashed."""
    url, store = _new(s3)
    write_shard(store, "rec", 70, np.random.default_rng(0))
    with _writer(store, "provisional") as writer:
        writer.append(np.full((H, W), 4.0, np.float32), timestamp_ns=0)
        writer.set_source(Source("sim", "test://rec", SHA), "rec")
        with pytest.raises(ShardExistsError):
            writer.commit()
    assert _open(s3, url).shard("rec").n_frames == 70 and _open(s3, url).unfinished() == []
    with _writer(store, "provisional") as writer:
        writer.append(np.full((H, W), 4.0, np.float32), timestamp_ns=0)
        writer.set_source(Source("sim", "test://rec", SHA), "rec")
        writer.replace = True
        writer.commit()
    ro = _open(s3, url)
    assert ro.shard_ids() == ["rec"] and ro.shard("rec").n_frames == 1 and ro.unfinished() == []
    assert keys_under(store.group.store, "shards/provisional") == []


def test_replace_swaps_the_whole_shard_and_holds_a_lease(s3: S3Server) -> None:
    url, store = _new(s3)
    write_shard(store, "rec", 70, np.random.default_rng(0))
    replacing = _writer(store, "rec", replace=True)
    replacing.append(np.full((H, W), 3.0, np.float32), timestamp_ns=0)
    with pytest.raises(StoreError, match="being rewritten"):
        _writer(_open(s3, url, "a"), "rec", replace=True)
    assert _open(s3, url).shard("rec").n_frames == 70  # the old shard is served meanwhile
    replacing.commit()
    shard = _open(s3, url).shard("rec")
    assert shard.n_frames == 1 and not shard.has("color")  # nothing of the old shard remains
    assert shard.read(["depth"])["depth"].max() == 3000
    assert _open(s3, url).unfinished() == []


# -- killed writers, info and gc --------------------------------------------------------------
_KILLED = """
import json, os, signal, sys
import numpy as np
from depthkit.store import ShardWriter, Source, open_store
from depthkit.geometry import Intrinsics
url, options = sys.argv[1], json.loads(sys.argv[2])
store = open_store(url, "a", options)
writer = ShardWriter(store, "killed", source=Source("sim", "test://killed", "ab" * 32), sequence="killed",
                     intrinsics=Intrinsics(50, 50, 24, 18))
for i in range(70):
    writer.append(np.full((36, 48), 1.0, np.float32), timestamp_ns=i)
writer._pool.submit(lambda: None).result()
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_killed_writer_is_reported_and_collected_after_an_age(s3: S3Server) -> None:
    url, store = _new(s3)
    write_shard(store, "kept", 3, np.random.default_rng(0))
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(_KILLED), url, json.dumps(s3.storage_options)],
        cwd=ROOT,
        capture_output=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        timeout=120,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-2000:]
    zs = store.group.store
    assert keys_under(zs, "shards/killed/depth")  # a claim and some arrays, no marker
    ro = _open(s3, url)
    assert ro.shard_ids() == ["kept"]
    (unfinished,) = summarize(ro)["unfinished"]
    assert unfinished["path"] == "shards/killed" and unfinished["state"] == "writing"
    assert unfinished["age_s"] is not None and unfinished["age_s"] < 600

    runner = CliRunner()
    info = runner.invoke(app, ["info", url, *_opts(s3)])
    assert info.exit_code == 0, info.output
    assert "shards/killed: unfinished (writing" in info.output
    check = runner.invoke(app, ["check", url, "--deep", *_opts(s3)])
    assert check.exit_code == 0 and "1 unfinished shard(s)" in check.output, check.output  # never read: not wrong

    young = runner.invoke(app, ["gc", url, "--older-than", "1h", *_opts(s3)])
    assert young.exit_code == 0, young.output
    assert "0 removed" in young.output and "1 younger than 1h left alone" in young.output
    assert keys_under(zs, "shards/killed")
    dry = runner.invoke(app, ["gc", url, "--older-than", "0s", "--dry-run", *_opts(s3)])
    assert "would remove shards/killed" in dry.output and keys_under(zs, "shards/killed")
    old = runner.invoke(app, ["gc", url, "--older-than", "0s", *_opts(s3)])
    assert old.exit_code == 0 and "removed shards/killed" in old.output, old.output
    assert keys_under(zs, "shards/killed") == []
    assert _open(s3, url).shard_ids() == ["kept"] and _open(s3, url).unfinished() == []
    write_shard(store, "killed", 2, np.random.default_rng(1))  # the id is free again
    assert _open(s3, url).shard_ids() == ["kept", "killed"]


def test_gc_rejects_a_bad_age(s3: S3Server) -> None:
    url, _ = _new(s3)
    result = CliRunner().invoke(app, ["gc", url, "--older-than", "soon", *_opts(s3)])
    assert result.exit_code == 2 and "expected an age" in result.output
    assert parse_age("1h30m").total_seconds() == 5400 and parse_age("45").total_seconds() == 45


# -- rewrites: labels, latents, removal ----------------------------------------------------------
def test_rewrite_labels_on_an_s3_store(s3: S3Server) -> None:
    url, store = _new(s3)
    data = write_shard(store, "rec", 70, np.random.default_rng(0))
    before = _open(s3, url).shard("rec")
    depth = before.read(["depth"])["depth"]
    new = np.where(data["instances"] == 1, 1, 0).astype(np.uint16)
    obj = before.objects()
    keep = obj["instance"] == 1
    table = {k: v[keep] for k, v in obj.items()}
    table["thin"] = np.zeros(int(keep.sum()), bool)
    rewrite_labels(store, "rec", objects=table, instances=new)
    after = _open(s3, url).shard("rec")
    assert after.attrs["labeled"] is False
    np.testing.assert_array_equal(after.read(["depth"])["depth"], depth)  # untouched
    valid = after.read(["valid"])["valid"]
    np.testing.assert_array_equal(after.read(["instances"])["instances"], np.where(valid, new, 0))
    assert set(after.objects()["instance"].tolist()) == {1}
    assert _open(s3, url).unfinished() == [] and keys_under(store.group.store, lease_path("shards", "rec")) == []


def test_label_auto_and_remove_on_an_s3_store(s3: S3Server) -> None:
    url, store = _new(s3)
    write_shard(store, "rec", 5, np.random.default_rng(0))
    report = label_auto(store, max_width_m=2.0)  # every object thin now: the table is rewritten
    assert report.shards["rec"]["rewritten"] == 1
    assert _open(s3, url).shard("rec").objects()["thin"].all()
    store.remove_shard("rec")
    assert _open(s3, url).shard_ids() == [] and keys_under(store.group.store, "shards/rec") == []


def test_latents_on_an_s3_store(s3: S3Server) -> None:
    from depthkit.models.latents import LATENT_ARRAY, write_latents

    url, store = _new(s3)
    write_shard(store, "rec", 5, np.random.default_rng(0))
    mu = np.arange(5 * 8, dtype=np.float32).reshape(5, 8)
    write_latents(store, "rec", {LATENT_ARRAY: mu}, {"checkpoint_sha256": "00" * 32})
    shard = _open(s3, url).shard("rec")
    np.testing.assert_array_equal(shard.array(LATENT_ARRAY)[:], mu)
    assert shard.has("depth") and shard.n_frames == 5


def test_a_killed_rewrite_is_finished_or_dropped_by_gc(s3: S3Server) -> None:
    url, store = _new(s3)
    write_shard(store, "ready", 3, np.random.default_rng(0))
    write_shard(store, "half", 3, np.random.default_rng(1))
    zs = store.group.store
    for sid in ("ready", "half"):  # both writers die before they apply their rewrite
        lease = take_lease(store, "shards", sid, "relabel")
        arr = zarr.open_group(zs, path=lease, mode="r+").create_array("latent_mu", shape=(3, 2), dtype="float32")
        arr[:] = 7.0
        if sid == "ready":
            attrs = dict(store.shard(sid).attrs) | {"labeled": False}
            mark_ready(zs, lease, "shards", sid, attrs, ["latent_mu"])
    ro = _open(s3, url)
    assert ro.shard_ids() == ["half", "ready"]  # still served as they were
    assert {u.path: u.state for u in ro.unfinished()} == {
        lease_path("shards", "half"): "staging",
        lease_path("shards", "ready"): "ready",
    }
    report = gc_store(url, "0s", storage_options=s3.storage_options)
    assert report.finished == [lease_path("shards", "ready")] and report.removed == [lease_path("shards", "half")]
    ro = _open(s3, url)
    assert ro.unfinished() == [] and ro.shard_ids() == ["half", "ready"]
    assert ro.shard("ready").has("latent_mu") and ro.shard("ready").attrs["labeled"] is False
    assert not ro.shard("half").has("latent_mu")


# -- the loader ---------------------------------------------------------------------------------
def test_loader_reads_an_s3_store_as_a_local_one(s3: S3Server, tmp_path: Path) -> None:
    from depthkit.data import StoreDataset, make_loader

    url, remote = _new(s3)
    local = create_store(tmp_path / "s.zarr", height=H, width=W)
    for store in (remote, local):
        write_shard(store, "a", 70, np.random.default_rng(5))
        write_shard(store, "b", 10, np.random.default_rng(6))
    ds_remote = StoreDataset(url, split=None, storage_options=s3.storage_options, with_instances=True)
    ds_local = StoreDataset(tmp_path / "s.zarr", split=None, with_instances=True)
    assert len(ds_remote) == len(ds_local) == 80
    for backend in ("thread", "process"):
        got = [b for b in make_loader(ds_remote, batch_size=16, workers=2, shuffle=False, backend=backend)]
        want = [b for b in make_loader(ds_local, batch_size=16, workers=2, shuffle=False, backend=backend)]
        assert len(got) == len(want) == 5
        for g, w in zip(got, want, strict=True):
            assert g.keys() == w.keys()
            for key in w:
                assert np.array_equal(g[key].numpy(), w[key].numpy()), (backend, key)


# -- races, where the store decides creates atomically (moto does not: see test_location.py) -------
def _memory_store() -> Store:
    from depthkit.store.location import Location
    from depthkit.store.store import StoreMeta

    meta = StoreMeta(H, W, 0.001, 10.0)
    group = zarr.open_group(zarr.storage.MemoryStore(), mode="w", attributes={"depthkit": meta.to_attrs()})
    group.create_group("shards")
    return Store("memory://race.zarr", group, meta, "a", location=Location("memory://race.zarr", "memory"))


def test_of_racing_writers_of_one_id_exactly_one_commits() -> None:
    from concurrent.futures import ThreadPoolExecutor

    store = _memory_store()

    def write(i: int) -> int | None:
        try:
            writer = _writer(store, "rec")
        except ShardExistsError:
            return None
        writer.append(np.full((H, W), 0.1 * (i + 1), np.float32), timestamp_ns=i)
        writer.commit()
        return i

    with ThreadPoolExecutor(8) as pool:
        won = [i for i in pool.map(write, range(8)) if i is not None]
    assert len(won) == 1
    depth = store.shard("rec").read(["depth"])["depth"]
    assert int(depth.max()) == round(100 * (won[0] + 1))


def test_racing_rewrites_of_one_shard_never_interleave() -> None:
    from concurrent.futures import ThreadPoolExecutor

    from depthkit.models.latents import LATENT_ARRAY, write_latents

    store = _memory_store()
    write_shard(store, "rec", 3, np.random.default_rng(0))

    def rewrite(i: int) -> int | None:
        try:
            write_latents(store, "rec", {LATENT_ARRAY: np.full((3, 4), i, np.float32)}, {"writer": i})
        except StoreError as exc:
            assert "being rewritten" in str(exc)
            return None
        return i

    with ThreadPoolExecutor(8) as pool:
        done = [i for i in pool.map(rewrite, range(8)) if i is not None]
    assert done  # the rewrites that found the lease free applied, one at a time
    values = np.asarray(store.shard("rec").array(LATENT_ARRAY)[:])
    assert len(np.unique(values)) == 1 and int(values[0, 0]) in done
    assert store.unfinished() == []


# -- migration ---------------------------------------------------------------------------------
def test_a_format_2_store_at_an_s3_url_migrates_in_place(s3: S3Server) -> None:
    from depthkit.errors import StoreVersionError
    from depthkit.store.commit import group_attrs, write_group_attrs

    url, store = _new(s3)
    write_shard(store, "rec", 70, np.random.default_rng(5))
    expected = _open(s3, url).shard("rec").digests
    zs = store.group.store
    write_group_attrs(
        zs, "shards/rec", {k: v for k, v in (group_attrs(zs, "shards/rec") or {}).items() if k != "digests"}
    )
    store.group.attrs["depthkit"] = dict(store.group.attrs["depthkit"]) | {"version": 2}  # as format 2 wrote it
    with pytest.raises(StoreVersionError, match="depthkit migrate"):
        _open(s3, url)
    r = CliRunner().invoke(app, ["migrate", url, *_opts(s3)])
    assert r.exit_code == 0 and "migrated from version 2" in r.output, r.output
    assert _open(s3, url).shard("rec").digests == expected
    r = CliRunner().invoke(app, ["check", url, "--deep", *_opts(s3)])
    assert r.exit_code == 0, r.output
