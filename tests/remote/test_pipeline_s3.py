"""The pipeline through the command line on a bucket of a real S3-protocol server (moto's, on
loopback) and on a local folder, with the same seeds: every stored array, the split, the
export and a short seVAE run must come out the same, byte for byte where the codec is
deterministic (all of depthkit's are)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import torch
import zarr

from depthkit.data.splits import load_split
from depthkit.models.checkpoint import load_checkpoint
from depthkit.models.latents import LATENT_ARRAY
from depthkit.samples.ros import write_demo_recording
from depthkit.store import format as fmt
from depthkit.store import open_store
from tests.remote.helpers import option_pairs, run_cli, stored_objects, with_options
from tests.s3server import S3Server

HEIGHT, WIDTH = 135, 240  # the smallest 16:9 size the seVAE takes is 133x230
Both = tuple[tuple[str, dict[str, Any]], str, Path]  # (bucket store, its options), local store, work folder


@pytest.fixture(autouse=True)
def quiet(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DEPTHKIT_QUIET", "1")
    torch.set_num_threads(1)


def _pipeline(store: str, options: list[str], recording: Path, out: Path) -> None:
    """init -> ingest sim and realsense -> label auto, export, import -> split -> export -> train sevae -> encode."""
    s = with_options(options)
    out.mkdir()
    run_cli("init", store, "--height", str(HEIGHT), "--width", str(WIDTH), *s)
    run_cli("ingest", "sim", store, "--worlds", "1", "--frames-per-world", "4", "--seed", "3", *s)
    run_cli("ingest", "realsense", store, str(recording), "--max-frames", "4", *s)
    run_cli("label", "auto", store, *s)
    run_cli("label", "export", store, str(out / "coco"), *s)
    run_cli("label", "import", store, str(out / "coco" / "annotations" / "instances_default.json"), *s)
    run_cli("preview", store, str(out / "preview.png"), "--n", "4", *s)
    run_cli("split", store, "--by", "frame", "--val", "0.34", "--seed", "1", *s)
    run_cli("export", store, str(out / "train.h5"), "--side", "train", *s)
    run_cli("export", store, str(out / "val.zarr"), "--side", "val", "--format", "zarr", *s)
    run_cli("info", store, "--json", *s)
    run_cli("train", "sevae", store, "--out", str(out / "run"), "--epochs", "1", "--batch", "4", "--workers", "0", *s)
    run_cli("encode", store, "--checkpoint", str(out / "run" / "last.pt"), "--batch", "8", *s)


def _without(attrs: Any, *keys: str) -> dict[str, Any]:
    """depthkit's attributes less `keys` (when, and from which store, a thing was written)."""
    found = dict(attrs)["depthkit"]
    found = json.loads(found) if isinstance(found, str) else dict(found)
    return {k: v for k, v in found.items() if k not in keys}


def _arrays(group: zarr.Group, prefix: str = "") -> Iterator[tuple[str, zarr.Array]]:
    for name, member in sorted(group.members()):
        if isinstance(member, zarr.Array):
            yield f"{prefix}{name}", member
        else:
            yield from _arrays(member, f"{prefix}{name}/")


@pytest.fixture(scope="module")
def both(s3: S3Server, tmp_path_factory: pytest.TempPathFactory) -> Both:
    """The pipeline once on the bucket and once on a local folder; (bucket store, options), local store, work dir."""
    work = tmp_path_factory.mktemp("pipeline")
    recording = write_demo_recording(work / "room.bag", n_frames=6)
    url = s3.fresh("pipeline")
    _pipeline(url, option_pairs(s3), recording, work / "remote")
    local = str(work / "local.zarr")
    _pipeline(local, [], recording, work / "local")
    return (url, s3.storage_options), local, work


def test_every_shard_chunk_is_the_same_bytes(both: Both) -> None:
    (url, options), local, _ = both
    remote_objects, local_objects = stored_objects(url, options), stored_objects(local, {})
    assert sorted(remote_objects) == sorted(local_objects)
    chunks = [k for k in local_objects if not k.endswith("zarr.json")]
    assert len(chunks) > 10  # depth, valid, instances, objects... of two shards
    for key in chunks:
        assert remote_objects[key] == local_objects[key], key
    # array metadata alike (shape, chunks, codecs); attributes say when, by whom and from which
    # checkpoint file (each pipeline has its own), compared in the next test
    for key in set(local_objects) - set(chunks):
        doc = json.loads(local_objects[key])
        if doc["node_type"] == "array":
            other = json.loads(remote_objects[key])
            assert {**other, "attributes": None} == {**doc, "attributes": None}, key


def test_stored_arrays_and_attributes_are_equal(both: Both) -> None:
    (url, options), local, _ = both
    remote, here = open_store(url, storage_options=options), open_store(local)
    assert remote.meta == here.meta and (remote.meta.height, remote.meta.width) == (HEIGHT, WIDTH)
    assert remote.shard_ids() == here.shard_ids() and len(here.shard_ids()) == 2
    assert {here.shard(sid).kind for sid in here.shard_ids()} == {"sim", "realsense"}
    for sid in here.shard_ids():
        a, b = (zarr.open_group(s.group.store, path=f"{fmt.SHARDS}/{sid}", mode="r") for s in (remote, here))
        assert _without(a.attrs, "created") == _without(b.attrs, "created"), sid
        names_a, names_b = dict(_arrays(a)), dict(_arrays(b))
        assert sorted(names_a) == sorted(names_b) and LATENT_ARRAY in names_b  # written by encode
        for name, arr in names_b.items():
            other = names_a[name]
            assert (other.dtype, other.shape, other.chunks) == (arr.dtype, arr.shape, arr.chunks), f"{sid}/{name}"
            assert np.array_equal(np.asarray(other[...]), np.asarray(arr[...])), f"{sid}/{name}"


def test_split_and_exports_are_equal(both: Both) -> None:
    (url, options), local, work = both
    sides = ("remote", "local")
    remote, here = open_store(url, storage_options=options), open_store(local)
    for side in ("train", "val"):
        got = load_split(remote, "default").frames(remote, side)
        want = load_split(here, "default").frames(here, side)
        assert [sid for sid, _ in got] == [sid for sid, _ in want]
        assert all(np.array_equal(f, g) for (_, f), (_, g) in zip(got, want, strict=True))
    with h5py.File(work / "remote" / "train.h5") as a, h5py.File(work / "local" / "train.h5") as b:
        assert sorted(a) == sorted(b) and len(b["depth"]) > 0
        assert _without(a.attrs, "created", "store") == _without(b.attrs, "created", "store")
        for name in b:
            assert np.array_equal(a[name][...], b[name][...]), name
    coco = [json.loads((work / side / "coco" / "annotations" / "instances_default.json").read_text()) for side in sides]
    assert coco[0]["annotations"] == coco[1]["annotations"] and coco[1]["annotations"]
    assert coco[0]["images"] == coco[1]["images"]
    for image in coco[1]["images"]:
        paths = [work / side / "coco" / "images" / image["file_name"] for side in sides]
        assert paths[0].read_bytes() == paths[1].read_bytes(), image["file_name"]
    # the same pixels (the PNG's title names each its own store)
    from PIL import Image

    previews = [np.asarray(Image.open(work / side / "preview.png")) for side in sides]
    assert np.array_equal(previews[0], previews[1])
    a_val, b_val = (dict(_arrays(zarr.open_group(work / side / "val.zarr", mode="r"))) for side in sides)
    assert sorted(a_val) == sorted(b_val) and b_val
    for name, arr in b_val.items():
        assert np.array_equal(np.asarray(a_val[name][...]), np.asarray(arr[...])), name


def test_training_from_the_bucket_matches_the_local_run(both: Both) -> None:
    (url, _options), _local, work = both
    remote = load_checkpoint(work / "remote" / "run" / "last.pt")
    here = load_checkpoint(work / "local" / "run" / "last.pt")
    assert remote["epoch"] == here["epoch"] == 1
    assert remote["config"]["store"] == url and "storage_options" not in remote["config"]
    config_json = (work / "remote" / "run" / "config.json").read_text()
    assert "secret" not in config_json and "endpoint_url" not in config_json  # credentials stay off disk
    assert remote["metrics"][0]["train_loss"] == here["metrics"][0]["train_loss"]
    for name, tensor in here["model"].items():
        assert torch.equal(remote["model"][name], tensor), name


def test_resume_reads_the_bucket_with_the_options_given_again(both: Both, s3: S3Server) -> None:
    (url, _options), _local, work = both
    run = work / "remote" / "run"
    args = ["train", "sevae", url, "--out", str(run), "--epochs", "2", "--resume"]
    run_cli(*args, *with_options(option_pairs(s3)))
    assert load_checkpoint(run / "last.pt")["epoch"] == 2
    assert "testing" not in (run / "config.json").read_text()
