from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from pycocotools.coco import COCO
from typer.testing import CliRunner

from cli.main import app
from depthkit.label import LabelError, export_coco, import_coco, label_auto, propose
from depthkit.store import open_store
from tests.conftest import tree_digest
from tests.label.helpers import synthetic_store
from tests.label.test_auto import real_store

runner = CliRunner()


def masks_by_frame(path: Path, shard_id: str) -> dict[int, set[tuple[str, bool, bytes]]]:
    shard = open_store(path).shard(shard_id)
    inst = shard.read(["instances"])["instances"]
    obj = shard.objects()
    out: dict[int, set[tuple[str, bool, bytes]]] = {f: set() for f in range(shard.n_frames)}
    for f, k, label, thin in zip(obj["frame"], obj["instance"], obj["label"], obj["thin"], strict=True):
        m = inst[f] == k
        if m.any():
            out[int(f)].add((str(label), bool(thin), np.packbits(m).tobytes()))
    return out


def uncompressed_rle(mask: np.ndarray) -> list[int]:
    """Column-major run lengths starting with zeros, as CVAT writes iscrowd masks."""
    flat = mask.ravel(order="F").astype(np.int8)
    change = np.flatnonzero(np.diff(flat)) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(bounds).tolist()
    return runs if flat[0] == 0 else [0, *runs]


def test_export_then_import_gives_identical_masks(tmp_path: Path) -> None:
    s = tmp_path / "s.zarr"
    synthetic_store(s, "sim", n=3, color=True)
    real_store_path = tmp_path / "r.zarr"
    store, _ = real_store(real_store_path)
    propose(store)
    for path, sid in ((s, "sim"), (real_store_path, "cam")):
        before = masks_by_frame(path, sid)
        json_path = export_coco(open_store(path), tmp_path / f"out-{sid}")
        doc = json.loads(json_path.read_text())
        assert len(doc["images"]) == 3
        assert "proposed" in {c["name"] for c in doc["categories"]}
        img = cv2.imread(str(json_path.parent.parent / "images" / doc["images"][1]["file_name"]))
        assert img is not None and img.shape == (270, 480, 3)
        coco = COCO(str(json_path))  # the file loads in the reference COCO API, masks as stored
        in_coco: dict[int, set[tuple[str, bool, bytes]]] = {f: set() for f in range(3)}
        for ann in coco.loadAnns(coco.getAnnIds()):
            frame = int(coco.imgs[ann["image_id"]]["file_name"].split("__f")[1][:6])
            name = coco.cats[ann["category_id"]]["name"]
            in_coco[frame].add((name, ann["attributes"]["thin"], np.packbits(coco.annToMask(ann) > 0).tobytes()))
        assert in_coco == before
        import_coco(open_store(path, "a"), json_path)
        assert masks_by_frame(path, sid) == before
        assert any(before.values())
    # proposals come back as proposals, not as ground truth
    obj = open_store(real_store_path).shard("cam").objects()
    assert not obj["thin"][obj["label"] == "proposed"].any() and (obj["label"] == "proposed").any()
    color = open_store(s).shard("sim").read(["color"], 0, 1)["color"][0]
    exported = cv2.imread(str(tmp_path / "out-sim" / "images" / "sim__f000000.png"))
    assert exported is not None
    np.testing.assert_array_equal(exported[..., ::-1], color)


def cvat_file(tmp_path: Path, masks: dict[str, list[Any]], size: tuple[int, int] = (270, 480)) -> Path:
    images = [
        {"id": i + 1, "file_name": f"images/{name}", "height": size[0], "width": size[1]}
        for i, name in enumerate(masks)
    ]
    anns: list[dict[str, Any]] = []
    for i, name in enumerate(masks):
        for seg in masks[name]:
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": i + 1,
                    "category_id": 1,
                    "segmentation": seg,
                    "area": 0,
                    "bbox": [0, 0, 0, 0],
                    "iscrowd": 1 if isinstance(seg, dict) else 0,
                    "attributes": {"occluded": False},
                }
            )
    doc = {
        "licenses": [],
        "info": {},
        "categories": [{"id": 1, "name": "wire", "supercategory": ""}],
        "images": images,
        "annotations": anns,
    }
    path = tmp_path / "instances_default.json"
    path.write_text(json.dumps(doc))
    return path


def test_cvat_iscrowd_rle_and_polygons_import(tmp_path: Path) -> None:
    s = tmp_path / "s.zarr"
    synthetic_store(s, "rec", n=3)
    untouched = masks_by_frame(s, "rec")
    wire = np.zeros((270, 480), bool)
    wire[100:104, 20:300] = True
    poly = [[400.0, 50.0, 404.0, 50.0, 404.0, 200.0, 400.0, 200.0]]
    path = cvat_file(tmp_path, {"rec__f000001.png": [{"size": [270, 480], "counts": uncompressed_rle(wire)}, poly]})
    r = runner.invoke(app, ["label", "import", str(s), str(path)])
    assert r.exit_code == 0, r.output
    shard = open_store(s).shard("rec")
    inst = shard.read(["instances", "valid"])["instances"]
    valid = shard.read(["valid"])["valid"][1]
    np.testing.assert_array_equal(inst[1] == 1, wire & valid)
    assert (inst[1] == 2).sum() > 0.9 * 4 * 150 and (inst[1] > 2).sum() == 0
    obj = shard.objects()
    rows = obj["frame"] == 1
    assert obj["label"][rows].tolist() == ["wire", "wire"] and obj["thin"][rows].all()
    assert abs(obj["width_m"][rows][0] - 4 * shard.depth_m(1, 2)[0][wire & valid].mean() / shard.intrinsics.fx) < 0.01
    after = masks_by_frame(s, "rec")
    assert after[0] == untouched[0] and after[2] == untouched[2]
    assert shard.attrs["labeled"] is True


@pytest.mark.parametrize(
    "case", ["unknown image", "wrong size", "bad runs", "bad string", "negative", "no image", "not json", "bad polygon"]
)
def test_bad_imports_change_nothing(tmp_path: Path, case: str) -> None:
    s = tmp_path / "s.zarr"
    synthetic_store(s, "rec", n=2)
    ok = {"size": [270, 480], "counts": [1000, 50, 270 * 480 - 1050]}
    masks: dict[str, list] = {"rec__f000000.png": [ok]}
    size = (270, 480)
    if case == "unknown image":
        masks["other__f000000.png"] = [ok]
    elif case == "wrong size":
        masks["rec__f000001.png"] = [{"size": [135, 240], "counts": [100, 5, 135 * 240 - 105]}]
    elif case == "bad runs":
        masks["rec__f000001.png"] = [{"size": [270, 480], "counts": [100, 5, 7]}]
    elif case == "bad string":
        masks["rec__f000001.png"] = [{"size": [270, 480], "counts": "3"}]
    elif case == "negative":
        masks["rec__f000001.png"] = [{"size": [270, 480], "counts": [-5, 270 * 480 + 5]}]
    elif case == "bad polygon":
        masks["rec__f000001.png"] = [[[1.0, 2.0, 3.0]]]
    path = cvat_file(tmp_path, masks, size)
    if case == "no image":
        doc = json.loads(path.read_text())
        doc["annotations"][0]["image_id"] = 99
        path.write_text(json.dumps(doc))
    elif case == "not json":
        path.write_text("{not json")
    before = tree_digest(s)
    with pytest.raises(LabelError, match=str(path)):
        import_coco(open_store(s, "a"), path)
    r = runner.invoke(app, ["label", "import", str(s), str(path)])
    assert r.exit_code == 2
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1 and str(path) in lines[0] and "Traceback" not in r.output
    assert tree_digest(s) == before


def test_cli_auto_and_export(tmp_path: Path) -> None:
    real_store(tmp_path / "s.zarr")
    r = runner.invoke(app, ["label", "auto", str(tmp_path / "s.zarr"), "--propose"])
    assert r.exit_code == 0, r.output
    assert "proposals" in r.output
    obj = open_store(tmp_path / "s.zarr").shard("cam").objects()
    assert (obj["label"] == "proposed").any()
    r = runner.invoke(app, ["label", "export", str(tmp_path / "s.zarr"), str(tmp_path / "out"), "--shard", "cam"])
    assert r.exit_code == 0, r.output
    assert len(list((tmp_path / "out" / "images").glob("*.png"))) == 3
    r = runner.invoke(app, ["label", "auto", str(tmp_path / "s.zarr"), "--max-width-m", "0"])
    assert r.exit_code == 2 and "max-width-m" in r.output
    r = runner.invoke(app, ["label", "auto", str(tmp_path / "nope")])
    assert r.exit_code == 2 and len([x for x in r.output.splitlines() if x.strip()]) == 1
    label_auto(open_store(tmp_path / "s.zarr", "a"))


def test_preview_shows_weights(tmp_path: Path) -> None:
    synthetic_store(tmp_path / "s.zarr", "rec", n=2)
    from depthkit.preview import frame_tiles

    tiles = frame_tiles(open_store(tmp_path / "s.zarr"), "rec", 0, 135)
    assert len(tiles) == 4
    heat = tiles[3]
    assert heat.shape[:2] == tiles[0].shape[:2] and heat.std() > 5
    r = runner.invoke(app, ["preview", str(tmp_path / "s.zarr"), str(tmp_path / "p.png"), "--n", "2"])
    assert r.exit_code == 0, r.output
    sheet = cv2.imread(str(tmp_path / "p.png"))
    assert sheet is not None and sheet.shape[1] > 4 * 240


def test_unmeasured_widths_export_as_strict_json(tmp_path: Path) -> None:
    """A width that could not be measured (NaN) is left out: JSON has no NaN, and import refuses one."""
    from depthkit.samples.frames import synthetic_frames
    from depthkit.store import ShardWriter, Source, create_store
    from tests.label.helpers import INTR, SHA

    store = create_store(tmp_path / "s.zarr")
    (frame,) = synthetic_frames(1, seed=0, fx=INTR.fx)
    with ShardWriter(store, "rec", source=Source("sim", "test://rec", SHA), sequence="rec", intrinsics=INTR) as w:
        w.append(frame.depth_m, timestamp_ns=0, instances=frame.instances)
        for k in frame.widths_m:
            w.add_object(0, k, pixels=int((frame.instances == k).sum()), width_m=float("nan"), thin=True, label="rod")
        w.commit()
    path = export_coco(store, tmp_path / "out")
    doc = json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in the export"))
    assert doc["annotations"] and all(a["attributes"] == {"thin": True} for a in doc["annotations"])
    assert sum(import_coco(open_store(tmp_path / "s.zarr", "a"), path).values()) == len(doc["annotations"])
