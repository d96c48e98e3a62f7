from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import scipy.io
from typer.testing import CliRunner

from cli.main import app
from depthkit.geometry import Intrinsics, fit_intrinsics
from depthkit.ingest.errors import IngestError
from depthkit.ingest.nyu import NYU_INTRINSICS, LabeledFile, ingest_nyu
from depthkit.samples.nyu import (
    DEMO_CLASSES,
    FILLER_M,
    HOLE,
    RAW_OFFSET_M,
    TABLE,
    UNLABELED,
    decode_color,
    write_demo_mat,
)
from depthkit.store import Store, open_store
from tests.conftest import tree_digest

runner = CliRunner()
REGION = Intrinsics(NYU_INTRINSICS.fx, NYU_INTRINSICS.fy, NYU_INTRINSICS.cx - 40, NYU_INTRINSICS.cy - 44)


@pytest.fixture(scope="module")
def demo_mat(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_demo_mat(tmp_path_factory.mktemp("nyu") / "nyu_depth_v2_labeled.mat", n_frames=4)


@pytest.fixture(scope="module")
def source(demo_mat: Path) -> dict[str, np.ndarray]:
    """The demo file read back with plain h5py, in image orientation."""
    with h5py.File(demo_mat, "r") as f:
        return {
            "raw": np.asarray(f["rawDepths"]).transpose(0, 2, 1),
            "filled": np.asarray(f["depths"]).transpose(0, 2, 1),
            "labels": np.asarray(f["labels"]).transpose(0, 2, 1),
            "instances": np.asarray(f["instances"]).transpose(0, 2, 1),
        }


@pytest.fixture(scope="module")
def ingested(demo_mat: Path, tmp_path_factory: pytest.TempPathFactory) -> Store:
    path = tmp_path_factory.mktemp("store") / "s.zarr"
    ingest_nyu(path, demo_mat)
    return open_store(path)


def _frames(store: Store) -> list[tuple[int, dict[str, Any]]]:
    """(file index, arrays) of every stored frame."""
    out = []
    for shard in store.shards():
        data = shard.read(["depth", "valid", "instances", "color"])
        data["depth_m"] = shard.depth_m()
        for j, i in enumerate(shard.extra["file_index"]):
            out.append((i, {k: v[j] for k, v in data.items()} | {"_shard": shard.id, "_j": j}))
    return sorted(out, key=lambda t: t[0])


def test_demo_file_has_the_matlab_layout(demo_mat: Path) -> None:
    head = demo_mat.read_bytes()[:128]
    assert head.startswith(b"MATLAB 7.3 MAT-file") and head[126:128] == b"IM"
    with h5py.File(demo_mat, "r") as f:
        assert f.userblock_size == 512
        assert f["depths"].shape == (4, 640, 480) and f["images"].shape == (4, 3, 640, 480)
        assert h5py.check_dtype(ref=f["names"].dtype) is h5py.Reference and f["names"].shape == (1, len(DEMO_CLASSES))
        assert "".join(map(chr, f[f["names"][0, 3]][()].ravel())) == "pole"
    with LabeledFile(demo_mat) as lf:
        assert lf.class_names == list(DEMO_CLASSES) and lf.scenes[:3] == ["kitchen_0001"] * 3
        frame = lf.frame(0)
        assert frame.depth_raw.shape == (480, 640) and frame.color.shape == (480, 640, 3)
        rows, cols = decode_color(frame.color)
        assert rows[300, 17] == 300 and cols[300, 17] == 17


def test_orientation_units_crop_and_intrinsics(ingested: Store, source: dict[str, np.ndarray]) -> None:
    shards = list(ingested.shards())
    assert {s.sequence for s in shards} == {"kitchen_0001", "office_0002"}
    assert sorted(s.n_frames for s in shards) == [1, 3]
    intr = shards[0].intrinsics
    assert intr == fit_intrinsics(REGION, (427, 561), (270, 480), "crop")
    assert shards[0].attrs["geometry"] == {
        "source_size": [427, 561],
        "fit": "crop",
        "resample": "mindepth",
        "far": "clip",
    }
    vv, uu = np.mgrid[0:270, 0:480]
    # where each stored pixel should come from, by the stored intrinsics and NYU's
    want_col = (uu - intr.cx) / intr.fx * NYU_INTRINSICS.fx + NYU_INTRINSICS.cx
    want_row = (vv - intr.cy) / intr.fy * NYU_INTRINSICS.fy + NYU_INTRINSICS.cy
    for i, fr in _frames(ingested):
        rows, cols = decode_color(fr["color"])
        assert np.abs(cols - want_col).max() < 1.2 and np.abs(rows - want_row).max() < 1.2
        valid = fr["valid"]
        assert 0.8 < valid.mean() < 1.0
        assert rows.min() >= 44 and rows.max() <= 470 and cols.min() >= 40 and cols.max() <= 600
        expect = source["raw"][i][rows, cols]
        np.testing.assert_allclose(fr["depth_m"][valid], expect[valid], atol=6e-4)
        assert not np.isclose(fr["depth_m"], FILLER_M, atol=1e-3).any()
        # depth grows to the right, in metres
        assert fr["depth_m"][valid].min() > 0.99 and fr["depth_m"][valid].max() < 5.02
        assert fr["depth_m"][:, :100][valid[:, :100]].mean() + 2.0 < fr["depth_m"][:, -100:][valid[:, -100:]].mean()
        hole = (rows >= HOLE[0].start) & (rows < HOLE[0].stop) & (cols >= HOLE[1].start) & (cols < HOLE[1].stop)
        deep_in_hole = (
            (want_row > HOLE[0].start + 2)
            & (want_row < HOLE[0].stop - 3)
            & (want_col > HOLE[1].start + 2)
            & (want_col < HOLE[1].stop - 3)
        )
        assert deep_in_hole.sum() > 1000 and not valid[deep_in_hole].any() and not valid[hole].any()
        assert (fr["depth"][~valid] == 0).all()


def test_instances_from_label_instance_pairs(ingested: Store, source: dict[str, np.ndarray]) -> None:
    for i, fr in _frames(ingested):
        shard = ingested.shard(fr["_shard"])
        obj = shard.objects()
        mine = obj["frame"] == fr["_j"]
        ids, labels, pixels = obj["instance"][mine], obj["label"][mine], obj["pixels"][mine]
        assert sorted(ids.tolist()) == list(range(1, len(ids) + 1))
        assert sorted(labels.tolist()) == ["floor", "pole", "pole", "table", "wall"]
        assert not obj["thin"].any()
        rows, cols = decode_color(fr["color"])
        src_label = source["labels"][i][rows, cols]
        src_inst = source["instances"][i][rows, cols]
        inst = fr["instances"]
        valid = fr["valid"]
        assert (inst[~valid] == 0).all()
        assert (inst[valid] == 0).tolist() == (src_label[valid] == 0).tolist()
        unlabeled = (rows >= UNLABELED[0].start) & (rows < UNLABELED[0].stop) & (cols >= UNLABELED[1].start)
        assert unlabeled.sum() > 500 and (inst[unlabeled & (cols < UNLABELED[1].stop)] == 0).all()
        for k, name, n in zip(ids, labels, pixels, strict=True):
            at = inst == k
            assert at.sum() == n
            pairs = set(zip(src_label[at].tolist(), src_inst[at].tolist(), strict=True))
            assert len(pairs) == 1
            ((label, _),) = pairs
            assert DEMO_CLASSES[label - 1] == name
        poles = ids[labels == "pole"]
        assert len(set(poles.tolist())) == 2


def test_measured_widths(ingested: Store) -> None:
    shard = next(s for s in ingested.shards() if s.sequence == "kitchen_0001")
    obj = shard.objects()
    first = obj["frame"] == 0
    width = dict(zip(obj["instance"][first].tolist(), obj["width_m"][first].tolist(), strict=True))
    label = dict(zip(obj["instance"][first].tolist(), obj["label"][first].tolist(), strict=True))
    table = next(w for k, w in width.items() if label[k] == "table")
    rows, _, d = TABLE
    true_table = (rows.stop - rows.start) * (d + RAW_OFFSET_M) / NYU_INTRINSICS.fy  # its smaller side
    assert table == pytest.approx(true_table, rel=0.1)
    poles = sorted(w for k, w in width.items() if label[k] == "pole")
    assert 0.002 < poles[0] < 0.012 and poles[1] < 0.05 and poles[1] < table / 5


def test_filled_depth_and_stretch(demo_mat: Path, source: dict[str, np.ndarray], tmp_path: Path) -> None:
    r = runner.invoke(
        app,
        [
            "ingest",
            "nyu",
            str(tmp_path / "s.zarr"),
            str(demo_mat),
            "--depth",
            "filled",
            "--fit",
            "stretch",
            "--frames",
            "3:4",
        ],
    )
    assert r.exit_code == 0, r.output
    store = open_store(tmp_path / "s.zarr")
    (shard,) = store.shards()
    assert shard.sequence == "office_0002" and shard.extra["file_index"] == [3]
    assert shard.extra["depth"] == "filled" and shard.extra["frames"] == "3:4"
    intr = shard.intrinsics
    assert intr.fx == pytest.approx(NYU_INTRINSICS.fx * 480 / 561)
    assert intr.cy == pytest.approx((NYU_INTRINSICS.cy - 44 + 0.5) * 270 / 427 - 0.5)
    ((i, fr),) = _frames(store)
    rows, cols = decode_color(fr["color"])
    assert rows.min() <= 45 and rows.max() >= 469 and cols.min() <= 41 and cols.max() >= 599
    valid = fr["valid"]
    np.testing.assert_allclose(fr["depth_m"][valid], source["filled"][i][rows, cols][valid], atol=6e-4)
    assert not np.allclose(fr["depth_m"][valid], source["raw"][i][rows, cols][valid], atol=6e-4)
    hole = (rows >= HOLE[0].start) & (rows < HOLE[0].stop) & (cols >= HOLE[1].start) & (cols < HOLE[1].stop)
    assert hole.sum() > 100 and not valid[hole].any()  # the valid mask comes from the raw depth


def test_splits_and_idempotency(demo_mat: Path, tmp_path: Path) -> None:
    splits = tmp_path / "splits.mat"
    scipy.io.savemat(splits, {"trainNdxs": np.array([[1.0], [3.0]]), "testNdxs": np.array([[2.0], [4.0]])})
    store_path = tmp_path / "s.zarr"
    args = ["ingest", "nyu", str(store_path), str(demo_mat), "--splits", str(splits)]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    store = open_store(store_path)
    by_scene = {s.sequence: s for s in store.shards()}
    assert by_scene["kitchen_0001"].extra["official_split"] == {"train": [0, 2], "test": [1]}
    assert by_scene["office_0002"].extra["official_split"] == {"train": [], "test": [0]}
    digest = tree_digest(store_path)
    r = runner.invoke(app, args)
    assert r.exit_code == 0 and "wrote 0 shard(s)" in r.output and tree_digest(store_path) == digest
    r = runner.invoke(app, ["ingest", "nyu", str(store_path), str(demo_mat), "--frames", "0:2"])
    assert r.exit_code == 0 and "wrote 1 shard(s), 2 frames" in r.output
    assert len(open_store(store_path).shard_ids()) == 3
    r = runner.invoke(app, [*args, "--replace"])
    assert r.exit_code == 0 and "wrote 2 shard(s), 4 frames" in r.output
    assert len(open_store(store_path).shard_ids()) == 3


def _copy(src: Path, dst: Path) -> Path:
    shutil.copy(src, dst)
    return dst


def _bad_files(demo_mat: Path, tmp: Path) -> dict[str, tuple[list[str], str]]:
    """name -> (extra CLI args after STORE, text the error line must contain)."""
    cases: dict[str, tuple[list[str], str]] = {}
    text = tmp / "notes.mat"
    text.write_text("not a mat file at all\n")
    cases["not hdf5"] = ([str(text)], "not an HDF5 file")
    v5 = tmp / "v5.mat"
    scipy.io.savemat(v5, {"depths": np.zeros((2, 2))})
    cases["v5 given"] = ([str(v5)], "MATLAB v5")
    missing = _copy(demo_mat, tmp / "missing.mat")
    with h5py.File(missing, "r+") as f:
        del f["rawDepths"]
    cases["missing key"] = ([str(missing)], "'rawDepths'")
    shape = _copy(demo_mat, tmp / "shape.mat")
    with h5py.File(shape, "r+") as f:
        del f["labels"]
        f.create_dataset("labels", (4, 480, 640), np.uint16)
    cases["shape"] = ([str(shape)], "'labels' has shape (4, 480, 640)")
    scenes = _copy(demo_mat, tmp / "scenes.mat")
    with h5py.File(scenes, "r+") as f:
        refs = f["scenes"][()]
        del f["scenes"]
        f.create_dataset("scenes", data=refs[:, :3])
    cases["scenes count"] = ([str(scenes)], "'scenes' has 3 entries")
    label = _copy(demo_mat, tmp / "label.mat")
    with h5py.File(label, "r+") as f:
        f["labels"][3, 200, 200] = 99  # in the last scene: earlier shards are committed first
    cases["label out of range"] = ([str(label)], "class index 99")
    cases["frames out of range"] = ([str(demo_mat), "--frames", "2:9"], "'2:9'")
    cases["splits is v7.3"] = ([str(demo_mat), "--splits", str(demo_mat)], "MATLAB v7.3")
    bad_splits = tmp / "bad_splits.mat"
    scipy.io.savemat(bad_splits, {"trainNdxs": np.array([[1], [5]]), "testNdxs": np.array([[2]])})
    cases["split index out of range"] = ([str(demo_mat), "--splits", str(bad_splits)], "index 5")
    no_test = tmp / "no_test.mat"
    scipy.io.savemat(no_test, {"trainNdxs": np.array([[1]])})
    cases["splits missing key"] = ([str(demo_mat), "--splits", str(no_test)], "'testNdxs'")
    cases["no file"] = ([str(tmp / "absent.mat")], "no such file")
    # links and label values (issue 30.9): one line each, not a traceback
    signed = _copy(demo_mat, tmp / "signed.mat")
    with h5py.File(signed, "r+") as f:
        values = f["labels"][()].astype(np.int16)
        values[3, 100, 100] = -1  # in the last scene: earlier shards are committed first
        del f["labels"]
        f.create_dataset("labels", data=values)
    cases["labels int16 -1"] = ([str(signed)], "class index -1 in 'labels'")
    loop = _copy(demo_mat, tmp / "loop.mat")
    with h5py.File(loop, "r+") as f:
        del f["depths"]
        f["depths"] = h5py.SoftLink("/depths_b")
        f["depths_b"] = h5py.SoftLink("/depths")
    cases["depths soft-link loop"] = ([str(loop)], "'depths' is a soft link that loops")
    dangling = _copy(demo_mat, tmp / "dangling.mat")
    with h5py.File(dangling, "r+") as f:
        del f["depths"]
        f["depths"] = h5py.SoftLink("/gone")
    cases["depths dangling soft link"] = ([str(dangling)], "'depths' is a soft link to '/gone', which is not in")
    external = _copy(demo_mat, tmp / "external.mat")
    with h5py.File(external, "r+") as f:
        del f["depths"]
        f["depths"] = h5py.ExternalLink(str(demo_mat), "/depths")  # a real file: it would be read
    cases["depths external link"] = ([str(external)], "'depths' is an external link to")
    return cases


def test_bad_inputs_one_line_exit_2_store_unchanged(demo_mat: Path, tmp_path: Path) -> None:
    store_path = tmp_path / "s.zarr"
    r = runner.invoke(app, ["ingest", "nyu", str(store_path), str(demo_mat), "--frames", "0:1"])
    assert r.exit_code == 0, r.output
    digest = tree_digest(store_path)
    for name, (args, needle) in _bad_files(demo_mat, tmp_path).items():
        r = runner.invoke(app, ["ingest", "nyu", str(store_path), *args])
        assert r.exit_code == 2, (name, r.output)
        lines = [line for line in r.output.splitlines() if line.strip()]
        assert len(lines) == 1 and "Traceback" not in r.output, (name, r.output)
        assert needle in lines[0], (name, lines[0])
        named = args[-1] if "--splits" in args else args[0]
        assert (named in lines[0]) if "--frames" not in args else (args[0] in lines[0]), (name, lines[0])
        assert tree_digest(store_path) == digest, name
        assert not open_store(store_path).stale_staging(), name
        r = runner.invoke(app, ["ingest", "nyu", str(tmp_path / f"new-{len(name)}.zarr"), *args])
        assert r.exit_code == 2 and not (tmp_path / f"new-{len(name)}.zarr").exists(), name


def test_library_raises_ingest_error(tmp_path: Path) -> None:
    text = tmp_path / "x.mat"
    text.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 64)  # an HDF5 signature with nothing behind it
    with pytest.raises(IngestError, match=str(text)):
        ingest_nyu(tmp_path / "s.zarr", text)
    assert not (tmp_path / "s.zarr").exists()


def test_far_depth_clipped_by_default_or_invalid(demo_mat: Path, tmp_path: Path) -> None:
    """In a store whose range ends at 3 m, NYU depth beyond it is clipped and valid, or invalid."""
    from depthkit.store import create_store

    got = {}
    for far in ("clip", "invalid"):
        store = create_store(tmp_path / f"{far}.zarr", height=270, width=480, max_depth_m=3.0)
        ingest_nyu(store, demo_mat, far=far)  # type: ignore[arg-type]
        assert all(s.attrs["geometry"]["far"] == far for s in store.shards())
        got[far] = _frames(store)
    beyond_any = False
    for (_, clip), (_, inval) in zip(got["clip"], got["invalid"], strict=True):
        extra = clip["valid"] & ~inval["valid"]
        assert not (inval["valid"] & ~clip["valid"]).any()  # clipping only adds valid pixels
        assert (clip["depth"][extra] == 3000).all()  # exactly the store's maximum
        both = inval["valid"]
        np.testing.assert_array_equal(clip["depth"][both], inval["depth"][both])
        assert (clip["depth"][~clip["valid"]] == 0).all()
        beyond_any |= bool(extra.any())
    assert beyond_any
    assert not all(f["valid"].all() for _, f in got["clip"])  # holes (sensor zeros) stay invalid


# scenes whose names clean alike (issue 30.2): kitchen/1 vs kitchen-1, a shared long prefix, scripts
ALIKE = ["kitchen/1", "kitchen-1", "a" * 60 + "x", "a" * 60 + "y", "日本", "한국"]


def test_scenes_that_clean_alike_get_their_own_shards(tmp_path: Path) -> None:
    mat = write_demo_mat(tmp_path / "alike.mat", n_frames=len(ALIKE), scenes=ALIKE)
    store_path = tmp_path / "s.zarr"
    args = ["ingest", "nyu", str(store_path), str(mat)]
    r = runner.invoke(app, args)
    assert r.exit_code == 0 and f"wrote {len(ALIKE)} shard(s), {len(ALIKE)} frames" in r.output, r.output
    store = open_store(store_path)
    assert sorted(s.sequence for s in store.shards()) == sorted(ALIKE)
    assert all(s.n_frames == 1 for s in store.shards())
    ids = set(store.shard_ids())
    assert len(ids) == len(ALIKE) and all(sid.startswith("nyu-") for sid in ids)
    r = runner.invoke(app, [*args, "--replace"])
    assert r.exit_code == 0 and f"wrote {len(ALIKE)} shard(s), {len(ALIKE)} frames" in r.output, r.output
    store = open_store(store_path)
    assert set(store.shard_ids()) == ids and sum(s.n_frames for s in store.shards()) == len(ALIKE)
    r = runner.invoke(app, args)
    assert r.exit_code == 0 and f"wrote 0 shard(s), 0 frames; {len(ALIKE)} already in" in r.output, r.output


def test_stores_keep_the_ids_they_were_ingested_with(
    demo_mat: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A store ingested before ids carried the scene name's hash: its shards keep their ids."""
    from depthkit.ingest.nyu import ingest as nyu_ingest
    from depthkit.store.ids import shard_id_for

    store_path = tmp_path / "s.zarr"
    with monkeypatch.context() as m:
        m.setattr(nyu_ingest, "named_shard_id", shard_id_for)  # the id rule of earlier versions
        ingest_nyu(store_path, demo_mat)
    old = set(open_store(store_path).shard_ids())
    assert len(old) == 2
    digest = tree_digest(store_path)
    assert ingest_nyu(store_path, demo_mat).written == [] and tree_digest(store_path) == digest
    result = ingest_nyu(store_path, demo_mat, replace=True)
    assert set(result.written) == old and set(open_store(store_path).shard_ids()) == old
    # a new frame range is a new run: its shards get today's ids
    ingest_nyu(store_path, demo_mat, frames="0:1")
    assert len(set(open_store(store_path).shard_ids()) - old) == 1


def test_a_batch_never_writes_one_id_twice() -> None:
    from depthkit.store.ids import named_shard_id, require_distinct_ids

    ids = [named_shard_id("nyu", name, "ab" * 32) for name in ALIKE]
    assert len(set(ids)) == len(ALIKE)
    require_distinct_ids(list(zip(ALIKE, ids, strict=True)), "f.mat")
    with pytest.raises(ValueError, match=r"f.mat: 'kitchen/1' and 'kitchen-1' would both be written as shard nyu-k"):
        require_distinct_ids([("kitchen/1", "nyu-kitchen-1-x"), ("kitchen-1", "nyu-kitchen-1-x")], "f.mat")
