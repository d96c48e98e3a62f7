"""Every field of a COCO file is checked before pycocotools sees it (issue: crashes, 15 GB)."""

from __future__ import annotations

import json
import os
import time
import tracemalloc
from pathlib import Path
from typing import Any

import pycocotools.mask as mask_utils
import pytest
from typer.testing import CliRunner

from cli.main import app
from depthkit.label import LabelError
from depthkit.label.coco_read import MAX_JSON_DEPTH, CocoFrame, check_nesting, read_coco
from depthkit.store import open_store
from depthkit.store.schema import load_schema
from tests.conftest import tree_digest
from tests.label.helpers import synthetic_store

runner = CliRunner()
H, W = 27, 48
FRAMES = {"rec": 3}


def _compressed(runs: list[int], h: int = H, w: int = W) -> str:
    return str(mask_utils.frPyObjects({"size": [h, w], "counts": runs}, h, w)["counts"].decode("ascii"))


def good_doc(h: int = H, w: int = W) -> dict[str, Any]:
    """Two images (frames 0 and 2), an uncompressed RLE, a compressed one and a polygon."""
    return {
        "images": [
            {"id": 1, "file_name": "rec__f000000.png", "height": h, "width": w},
            {"id": 2, "file_name": "images/rec__f000002.jpg", "height": h, "width": w},
        ],
        "categories": [{"id": 1, "name": "wire"}, {"id": 2, "name": "proposed"}],
        "annotations": [
            {
                "id": 1,
                "image_id": 1,
                "category_id": 1,
                "segmentation": {"size": [h, w], "counts": [h * w // 2, 20, h * w - h * w // 2 - 20]},
            },
            {
                "id": 2,
                "image_id": 2,
                "category_id": 2,
                "segmentation": {"size": [h, w], "counts": _compressed([10, 5, h * w - 15], h, w)},
            },
            {
                "id": 3,
                "image_id": 2,
                "category_id": 1,
                "segmentation": [[1.0, 1.0, 20.0, 1.0, 20.0, 5.0, 1.0, 5.0]],
                "attributes": {"thin": False},
            },
        ],
    }


def write(tmp_path: Path, doc: Any, name: str = "coco.json") -> Path:
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return p


def test_good_file_reads_back(tmp_path: Path) -> None:
    doc = good_doc()
    masks = read_coco(write(tmp_path, doc), (H, W), FRAMES, "store")
    assert set(masks) == {CocoFrame("rec", 0), CocoFrame("rec", 2)}
    ((rle0, label0, thin0),) = masks[CocoFrame("rec", 0)]
    assert (label0, thin0) == ("wire", True)
    m = mask_utils.decode(rle0).ravel(order="F")
    half = H * W // 2
    assert m[:half].sum() == 0 and m[half : half + 20].all() and m[half + 20 :].sum() == 0
    (_, l1, t1), (rle2, l2, t2) = masks[CocoFrame("rec", 2)]
    assert (l1, t1, l2, t2) == ("proposed", False, "wire", False)
    assert mask_utils.decode(rle2).sum() > 50


def _set(doc: dict[str, Any], where: str, value: Any) -> None:
    """Set a field given as 'annotations.0.segmentation' (list indices as numbers)."""
    keys: list[Any] = [int(k) if k.isdigit() else k for k in where.split(".")]
    target: Any = doc
    for k in keys[:-1]:
        target = target[k]
    target[keys[-1]] = value


POLY = "annotations.2.segmentation"
BAD: dict[str, tuple[str, Any, str]] = {
    # the crashes and explosions
    "polygon 1e308": (POLY, [[1.0, 1.0, 1e308, 1.0, 20.0, 5.0]], "outside the 48x27 image"),
    "polygon nan": (POLY, [[1.0, 1.0, float("nan"), 1.0, 20.0, 5.0]], "not finite"),
    "polygon inf": (POLY, [[1.0, 1.0, float("inf"), 1.0, 20.0, 5.0]], "not finite"),
    "polygon 1e8": (POLY, [[1.0, 1.0, 1e8, 1.0, 1e8, 1e8]], "outside the 48x27 image"),
    "polygon huge int": (POLY, [[1, 1, 10**400, 1, 20, 5]], "no float can hold"),
    "polygon negative": (POLY, [[-5.0, 1.0, 20.0, 1.0, 20.0, 5.0]], "(-5, 1) outside"),
    "polygon odd": (POLY, [[1.0, 1.0, 20.0, 1.0, 20.0, 5.0, 3.0]], "odd number"),
    "polygon short": (POLY, [[1.0, 1.0, 20.0, 1.0]], "minItems is 6"),
    "polygon strings": (POLY, [["1", 1.0, 20.0, 1.0, 20.0, 5.0]], "must be of type number"),
    "polygon bools": (POLY, [[True, 1.0, 20.0, 1.0, 20.0, 5.0]], "must be of type number"),
    "rle 2**40": ("annotations.0.segmentation.counts", [2**40, H * W - 2**40], "above the maximum"),
    "rle wrong sum": ("annotations.0.segmentation.counts", [100, 5, 7], f"the image has {H * W}"),
    "rle negative": ("annotations.0.segmentation.counts", [-5, H * W + 5], "below the minimum 0"),
    "rle floats": ("annotations.0.segmentation.counts", [100.5, H * W - 100.5], "must be of type integer"),
    "rle size": ("annotations.0.segmentation.size", [H, W + 1], "not the store's"),
    "rle size type": ("annotations.0.segmentation.size", "27x48", "must be of type array"),
    "rle string overflow": ("annotations.1.segmentation.counts", "o" * 30 + "1", "longer than any mask"),
    "rle string chars": ("annotations.1.segmentation.counts", "ab~", "outside the RLE alphabet"),
    "rle string truncated": ("annotations.1.segmentation.counts", "`", "truncated"),
    "rle string wrong sum": ("annotations.1.segmentation.counts", "34", f"the image has {H * W}"),
    "segmentation neither": ("annotations.0.segmentation", 5, "neither an RLE mask nor a list of polygons"),
    "annotation id list": ("annotations.0.id", [1], "annotations[0].id: must be of type integer"),
    "annotation id dict": ("annotations.0.id", {"a": 1}, "annotations[0].id: must be of type integer"),
    "annotation id string": ("annotations.1.id", "2", "annotations[1].id: must be of type integer"),
    "annotation id bool": ("annotations.1.id", True, "annotations[1].id: must be of type integer"),
    "image id list": ("images.0.id", [1], "images[0].id: must be of type integer"),
    "image id huge": ("images.0.id", 2**70, "images[0].id: is 1180591620717411303424, above"),
    "category id mixed": ("categories.1.id", "2", "categories[1].id: must be of type integer"),
    "image_id dict": ("annotations.0.image_id", {}, "annotations[0].image_id: must be of type integer"),
    "missing id": ("annotations.0", {"image_id": 1, "category_id": 1, "segmentation": [[1, 1, 5, 1, 5, 5]]}, "'id'"),
    "duplicate image id": ("images.1.id", 1, "image id 1 appears twice"),
    "duplicate annotation id": ("annotations.1.id", 1, "annotation id 1 appears twice"),
    "unknown image": ("annotations.0.image_id", 99, "names no image"),
    "unknown category": ("annotations.0.category_id", 99, "unknown category 99"),
    "image elsewhere": ("images.0.file_name", "other__f000000.png", "is not a frame of store"),
    "frame out of range": ("images.0.file_name", "rec__f000003.png", "is not a frame of store"),
    "image size": ("images.0.height", H + 1, "the store is 27x48"),
    "image height type": ("images.0.height", "27", "must be of type integer"),
    "thin not bool": ("annotations.2.attributes", {"thin": "false"}, "attributes.thin: must be of type boolean"),
    "category name": ("categories.0.name", ["wire"], "categories[0].name: must be of type string"),
    # attributes: every number finite (JSON has no NaN), width_m a width (issue 29.15)
    "width_m nan": ("annotations.2.attributes", {"width_m": float("nan")}, "annotation 3: attributes.width_m is NaN"),
    "width_m inf": ("annotations.0.attributes", {"width_m": float("inf")}, "annotation 1: attributes.width_m is Inf"),
    "other attribute -inf": ("annotations.1.attributes", {"rotation": float("-inf")}, "annotation 2: attributes.rota"),
    "width_m negative": ("annotations.2.attributes", {"width_m": -0.5}, "annotation 3: attributes.width_m: is -0.5, "),
    "width_m huge": ("annotations.2.attributes", {"width_m": 1e300}, "annotation 3: attributes.width_m: is 1e+300, a"),
    "width_m string": ("annotations.2.attributes", {"width_m": "0.1"}, "attributes.width_m: must be of type number"),
    "nan outside annotations": ("images.0.height", float("nan"), "images[0].height is NaN (not finite"),
    "images not list": ("images", {"id": 1}, "needs 'images' and 'annotations' lists"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_field_is_named(tmp_path: Path, case: str) -> None:
    where, value, fragment = BAD[case]
    doc = good_doc()
    _set(doc, where, value)
    path = write(tmp_path, json.dumps(doc))  # NaN and Infinity as Python's json writes them
    with pytest.raises(LabelError) as info:
        read_coco(path, (H, W), FRAMES, "store")
    message = str(info.value)
    assert message.startswith(f"{path}: ") and fragment in message and "\n" not in message
    assert len(message) < 300


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("{not json", "not a readable COCO JSON file"),
        ("[" * 100_000 + "]" * 100_000, "not a readable COCO JSON file"),
        ('{"images": [], "annotations": [], "x": ' + "9" * 5000 + "}", "not a readable COCO JSON file"),
        ("[]", "not a COCO instances file"),
    ],
)
def test_unreadable_json(tmp_path: Path, text: str, fragment: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(LabelError, match=fragment):
        read_coco(path, (H, W), FRAMES, "store")
    (tmp_path / "bytes.json").write_bytes(b"\xff\xfe{")
    with pytest.raises(LabelError, match="not a readable"):
        read_coco(tmp_path / "bytes.json", (H, W), FRAMES, "store")


def test_long_masks_are_checked_quickly(tmp_path: Path) -> None:
    """A thousand-run RLE per annotation: every run is still checked, a bad one still named."""
    runs = [1] * (H * W)
    doc = good_doc()
    doc["annotations"] = [
        {"id": i + 1, "image_id": 1, "category_id": 1, "segmentation": {"size": [H, W], "counts": runs}}
        for i in range(20)
    ]
    assert len(read_coco(write(tmp_path, doc), (H, W), FRAMES, "store")[CocoFrame("rec", 0)]) == 20
    doc["annotations"][7]["segmentation"]["counts"] = [*runs[:-1], "1"]
    with pytest.raises(LabelError, match=rf"annotations\[7\]\.segmentation\.counts\[{H * W - 1}\]"):
        read_coco(write(tmp_path, doc), (H, W), FRAMES, "store")


def test_schema_is_the_published_contract() -> None:
    schema = load_schema("coco-import.schema.json")
    assert schema["required"] == ["images", "annotations"]
    assert schema["$defs"]["rle"]["properties"]["counts"]["anyOf"][1]["items"]["maximum"] == 2**32 - 1


@pytest.mark.parametrize("case", ["polygon 1e308", "polygon nan", "rle 2**40", "annotation id list"])
def test_cli_one_line_store_unchanged(tmp_path: Path, case: str) -> None:
    """Through ``depthkit label import`` on a 270x480 store: exit 2, one line, same bytes."""
    s = tmp_path / "s.zarr"
    synthetic_store(s, "rec", n=3)
    doc = good_doc(270, 480)
    where, value, fragment = BAD[case]
    if case == "rle 2**40":
        value = [2**40, 270 * 480 - 2**40]
    _set(doc, where, value)
    path = write(tmp_path, json.dumps(doc))
    before = tree_digest(s)
    r = runner.invoke(app, ["label", "import", str(s), str(path)])
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert r.exit_code == 2, r.output
    assert len(lines) == 1 and str(path) in lines[0] and fragment.replace("48x27", "480x270") in lines[0]
    assert tree_digest(s) == before
    # the same file without the bad field imports
    r = runner.invoke(app, ["label", "import", str(s), str(write(tmp_path, good_doc(270, 480)))])
    assert r.exit_code == 0, r.output
    obj = open_store(s).shard("rec").objects()
    assert obj["label"][obj["frame"] == 0].tolist() == ["wire"] and obj["thin"][obj["frame"] == 0].all()
    assert "wire" in obj["label"][obj["frame"] == 2].tolist() and not obj["thin"][obj["frame"] == 2].any()


def test_nan_in_a_polygon_is_named_by_annotation(tmp_path: Path) -> None:
    doc = good_doc()
    doc["annotations"][2]["segmentation"] = [[1.0, 1.0, float("nan"), 1.0, 20.0, 5.0]]
    with pytest.raises(LabelError, match=r"annotation 3: segmentation\[0\]\[2\] is NaN \(not finite"):
        read_coco(write(tmp_path, json.dumps(doc)), (H, W), FRAMES, "store")


def test_good_width_attribute_reads(tmp_path: Path) -> None:
    doc = good_doc()
    doc["annotations"][2]["attributes"] = {"thin": False, "width_m": 0.012, "occluded": False}
    masks = read_coco(write(tmp_path, doc), (H, W), FRAMES, "store")
    assert [thin for _, _, thin in masks[CocoFrame("rec", 2)]] == [False, False]


def _dense(groups: int) -> str:
    """A COCO-shaped file whose annotations are ``[[[[0]]]]`` groups: 4 lists per 10 bytes."""
    return '{"images": [], "annotations": [' + ",".join(["[[[[0]]]]"] * groups) + "]}"


def test_dense_brackets_refused_before_parsing_in_little_memory(tmp_path: Path) -> None:
    """400k groups (4 MB) parse into well over 100 MB of lists; refused having used a few MB."""
    path = write(tmp_path, _dense(400_000))
    tracemalloc.start()
    try:
        t0 = time.perf_counter()
        with pytest.raises(LabelError, match="lists and objects in the first") as info:
            read_coco(path, (H, W), FRAMES, "store")
        elapsed = time.perf_counter() - t0
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert str(info.value).startswith(f"{path}: not a readable COCO JSON file")
    assert peak < 24e6, f"peak {peak / 1e6:.0f} MB"
    assert elapsed < 2.0


def test_nesting_deeper_than_coco_refused(tmp_path: Path) -> None:
    doc = good_doc()
    deep: Any = [0]
    for _ in range(MAX_JSON_DEPTH):
        deep = [deep]
    doc["annotations"][0]["extra"] = deep
    with pytest.raises(LabelError, match=f"nested deeper than {MAX_JSON_DEPTH}, at byte"):
        read_coco(write(tmp_path, doc), (H, W), FRAMES, "store")
    # brackets and escaped quotes inside strings are text, not nesting
    doc = good_doc()
    doc["categories"][0]["name"] = '\\"[[[[[[[[[[' + "{" * 40 + "\\"
    doc["info"] = {"description": "[" * 5000}
    assert read_coco(write(tmp_path, doc), (H, W), FRAMES, "store")


def test_nesting_scan_carries_state_across_blocks(tmp_path: Path) -> None:
    """A string full of brackets, split by the scan's block edges at every offset, is still text."""
    for pad in (0, 1, 2, 3, 262_140, 262_141, 262_142, 262_143):
        text = '{"a": "' + "x" * pad + '\\\\\\"' + "[" * 300_000 + '"}'
        check_nesting(text.encode(), tmp_path / "f.json")
    with pytest.raises(LabelError, match="nested deeper"):
        check_nesting(('{"a": "' + "x" * 262_138 + '\\\\", "b": ' + "[" * 20 + "]" * 20 + "}").encode(), tmp_path)


def test_file_over_the_cap_refused_unread(tmp_path: Path) -> None:
    path = write(tmp_path, good_doc())
    size = path.stat().st_size
    assert read_coco(path, (H, W), FRAMES, "store", max_bytes=size)
    with pytest.raises(LabelError, match=rf"is {size} bytes, more than the {size - 1} bytes allowed \(--max-json-mb\)"):
        read_coco(path, (H, W), FRAMES, "store", max_bytes=size - 1)


def test_devices_fifos_and_folders_refused(tmp_path: Path) -> None:
    """``/dev/zero`` never ends and a fifo blocks: both are refused, not read."""
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)
    for path in (Path("/dev/zero"), fifo, tmp_path):
        t0 = time.perf_counter()
        with pytest.raises(LabelError, match="not a regular file"):
            read_coco(path, (H, W), FRAMES, "store")
        assert time.perf_counter() - t0 < 1.0


def test_cli_max_json_mb(tmp_path: Path) -> None:
    """``--max-json-mb`` lowers the cap: a file just over it is one line, the store unchanged."""
    s = tmp_path / "s.zarr"
    synthetic_store(s, "rec", n=3)
    path = write(tmp_path, good_doc(270, 480))
    cap_mb = (path.stat().st_size - 1) / 1e6
    before = tree_digest(s)
    r = runner.invoke(app, ["label", "import", str(s), str(path), "--max-json-mb", str(cap_mb)])
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert r.exit_code == 2 and len(lines) == 1 and "--max-json-mb" in lines[0] and str(path) in lines[0], r.output
    assert tree_digest(s) == before
    r = runner.invoke(app, ["label", "import", str(s), "/dev/zero"])
    assert r.exit_code == 2 and "/dev/zero: not a regular file" in r.output, r.output
    r = runner.invoke(app, ["label", "import", str(s), str(path), "--max-json-mb", "1"])
    assert r.exit_code == 0, r.output
