"""Reading a COCO instances file, every field checked before pycocotools sees any of it.

pycocotools trusts its input: polygon coordinates of 1e308 or NaN crash it (or come back as
masks), 1e8 makes it allocate gigabytes, RLE runs of 2**40 overflow its uint32 counts, and
ids of other types raise ``TypeError`` deep inside. So the file is checked here, first
against ``schemas/coco-import.schema.json`` (types and required fields), then against the
store (image sizes, mask sizes, runs covering exactly height x width pixels, finite polygon
coordinates inside the image, unique ids, references that resolve). The first problem is
one `LabelError` naming the file and the field; only then are masks built.
"""

from __future__ import annotations

import json
import re
import reprlib
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pycocotools.mask as mask_utils

from depthkit.label.errors import LabelError
from depthkit.label.weights import PROPOSED_LABEL
from depthkit.store.schema import load_schema

__all__ = [
    "COCO_SCHEMA",
    "COORD_TOLERANCE_PX",
    "CocoFrame",
    "Rle",
    "frame_file_name",
    "parse_frame_file_name",
    "read_coco",
]

COCO_SCHEMA = "coco-import.schema.json"
# CVAT and Label Studio write polygon vertices on the image border (x = width); pycocotools
# clips, so a pixel beyond the border is harmless, anything farther is a wrong file.
COORD_TOLERANCE_PX = 1.0
_MAX_RUN_DIGITS = 7  # 7 x 5 bits cover any run of a 65535 x 65535 image
_NAME = re.compile(r"^(?P<shard>.+)__f(?P<frame>\d+)(?:\.[A-Za-z0-9]+)?$")
_SHORT = reprlib.Repr()
_SHORT.maxstring, _SHORT.maxlist, _SHORT.maxdict, _SHORT.maxother = 40, 4, 3, 40
_SHORT.maxlevel, _SHORT.maxlong = 2, 40
_MAX_SHOWN = 120  # characters of a bad value in an error line

Rle = dict[str, Any]  # pycocotools' compressed RLE: {"size": [h, w], "counts": bytes}


@dataclass(frozen=True)
class CocoFrame:
    shard: str
    frame: int


def frame_file_name(shard_id: str, frame: int) -> str:
    return f"{shard_id}__f{frame:06d}.png"


def parse_frame_file_name(name: str) -> tuple[str, int] | None:
    """(shard id, frame) from an exported file name, or None for any other name."""
    m = _NAME.match(Path(name.replace("\\", "/")).name)
    return (m["shard"], int(m["frame"])) if m else None


def _load_json(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise LabelError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise LabelError(f"{path}: not a readable COCO JSON file ({exc})") from None
    try:
        return json.loads(text)
    except RecursionError:
        raise LabelError(f"{path}: not a readable COCO JSON file (nested too deeply)") from None
    except ValueError as exc:  # JSONDecodeError, integers of more than 4300 digits
        raise LabelError(f"{path}: not a readable COCO JSON file ({exc})") from None


def _skeleton(doc: Any) -> Any:
    """`doc` with long number lists (RLE counts, polygons) cut short once every item is checked.

    jsonschema takes seconds per million numbers; a plain type check of each takes
    milliseconds. A list that fails it is kept whole, so the schema names the item.
    """
    anns = doc.get("annotations") if isinstance(doc, dict) else None
    if not isinstance(anns, list):
        return doc
    out = []
    for ann in anns:
        seg = ann.get("segmentation") if isinstance(ann, dict) else None
        if isinstance(seg, dict) and isinstance(seg.get("counts"), list):
            counts = seg["counts"]
            if all(type(c) is int and 0 <= c <= 0xFFFFFFFF for c in counts):
                ann = {**ann, "segmentation": {**seg, "counts": counts[:1]}}
        elif (
            isinstance(seg, list)
            and all(isinstance(p, list) and len(p) >= 6 for p in seg)
            and all(type(v) in (int, float) for p in seg for v in p)
        ):
            ann = {**ann, "segmentation": [p[:6] for p in seg]}
        out.append(ann)
    return {**doc, "annotations": out}


def _field(path: Any) -> str:
    parts = [f"[{p}]" if isinstance(p, int) else f".{p}" for p in path]
    return "".join(parts).lstrip(".") or "the document"


def _inline(node: Any, defs: dict[str, Any]) -> Any:
    """`node` with every ``{"$ref": "#/$defs/x"}`` replaced by x (the schema has no cycles)."""
    if isinstance(node, dict):
        if "$ref" in node:
            return _inline(defs[node["$ref"].removeprefix("#/$defs/")], defs)
        return {k: _inline(v, defs) for k, v in node.items() if k != "$defs"}
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    return node


@cache
def _validator() -> jsonschema.Draft202012Validator:
    """The schema's validator, references resolved once here (twice as fast on every object)."""
    schema = load_schema(COCO_SCHEMA)
    return jsonschema.Draft202012Validator(_inline(schema, schema["$defs"]))


def _check_schema(doc: Any, path: Path) -> None:
    error = jsonschema.exceptions.best_match(_validator().iter_errors(_skeleton(doc)))
    if error is None:
        return
    where = _field(error.absolute_path)
    got = _SHORT.repr(error.instance)
    got = got if len(got) <= _MAX_SHOWN else got[: _MAX_SHOWN - 3] + "..."
    if error.validator == "type":
        what = f"must be of type {error.validator_value}, got {got}"
    elif error.validator == "anyOf" and where.endswith("segmentation"):
        what = f"is neither an RLE mask nor a list of polygons: {got}"
    elif error.validator == "required":
        what = error.message
    elif error.validator in ("minimum", "maximum"):
        side = "below" if error.validator == "minimum" else "above"
        what = f"is {got}, {side} the {error.validator} {error.validator_value}"
    elif error.validator in ("minItems", "maxItems", "minLength", "maxLength"):
        what = f"has {len(error.instance)} items where the {error.validator} is {error.validator_value}: {got}"
    elif error.validator == "pattern":
        what = f"{got} has characters outside the RLE alphabet"
    else:
        what = f"{got} is not accepted ({error.validator})"
    raise LabelError(f"{path}: {where}: {what}")


def _compressed_counts(counts: str, pixels: int) -> list[int]:
    """Run lengths of a COCO compressed RLE string, decoded as pycocotools does (checked)."""
    out: list[int] = []
    data = counts.encode("ascii")
    if len(data) > _MAX_RUN_DIGITS * (pixels + 1):
        raise ValueError("longer than any mask of this size")
    p = 0
    while p < len(data):
        x, k, more = 0, 0, True
        while more:
            if p >= len(data):
                raise ValueError("truncated counts string")
            if k >= _MAX_RUN_DIGITS:
                raise ValueError("a run is longer than any mask of this size")
            c = data[p] - 48
            if not 0 <= c < 64:
                raise ValueError(f"character {chr(data[p])!r} is not RLE")
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and c & 0x10:
                x |= -1 << (5 * k)
        if len(out) > 2:
            x += out[-2]
        if not 0 <= x <= pixels:
            raise ValueError(f"run {len(out)} is {x}, not within 0..{pixels}")
        out.append(x)
    return out


def _rle(seg: dict[str, Any], h: int, w: int) -> Rle:
    size, counts = seg["size"], seg["counts"]
    if list(size) != [h, w]:
        raise ValueError(f"mask size {size} is not the store's {[h, w]}")
    runs = _compressed_counts(counts, h * w) if isinstance(counts, str) else [int(c) for c in counts]
    if sum(runs) != h * w:
        raise ValueError(f"RLE runs cover {sum(runs)} pixels, the image has {h * w}")
    if isinstance(counts, str):
        return {"size": [h, w], "counts": counts.encode("ascii")}
    return dict(mask_utils.frPyObjects({"size": [h, w], "counts": runs}, h, w))


def _polygons(seg: list[list[Any]], h: int, w: int) -> Rle:
    polys = []
    for i, p in enumerate(seg):
        if len(p) % 2:
            raise ValueError(f"polygon {i} has an odd number of coordinates ({len(p)})")
        try:
            xy = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        except (OverflowError, ValueError, TypeError):
            raise ValueError(f"polygon {i} has a coordinate no float can hold") from None
        if not np.isfinite(xy).all():
            raise ValueError(f"polygon {i} has a coordinate that is not finite")
        t = COORD_TOLERANCE_PX
        outside = (xy[:, 0] < -t) | (xy[:, 0] > w + t) | (xy[:, 1] < -t) | (xy[:, 1] > h + t)
        if outside.any():
            x, y = xy[int(np.argmax(outside))]
            raise ValueError(f"polygon {i} has the point ({x:g}, {y:g}) outside the {w}x{h} image")
        polys.append(xy.ravel().tolist())
    return dict(mask_utils.merge(mask_utils.frPyObjects(polys, h, w)))


def _unique_ids(items: list[dict[str, Any]], what: str, path: Path) -> None:
    seen: set[int] = set()
    for item in items:
        if item["id"] in seen:
            raise LabelError(f"{path}: {what} id {item['id']} appears twice")
        seen.add(item["id"])


def read_coco(
    json_path: str | Path, shape: tuple[int, int], n_frames: dict[str, int], store_name: str
) -> dict[CocoFrame, list[tuple[Rle, str, bool]]]:
    """The file's masks per frame (label, thin) for a store of frames `shape` holding the
    shards `n_frames` (id -> frames); `LabelError` on the first field that is wrong."""
    path = Path(json_path)
    h, w = shape
    doc = _load_json(path)
    if not isinstance(doc, dict) or not all(isinstance(doc.get(k), list) for k in ("images", "annotations")):
        raise LabelError(f"{path}: not a COCO instances file (needs 'images' and 'annotations' lists)")
    _check_schema(doc, path)
    images, anns, cats = doc["images"], doc["annotations"], doc.get("categories", [])
    for items, what in ((images, "image"), (anns, "annotation"), (cats, "category")):
        _unique_ids(items, what, path)
    frames: dict[int, CocoFrame] = {}
    for img in images:
        name = img["file_name"]
        parsed = parse_frame_file_name(name)
        if parsed is None or parsed[0] not in n_frames or not 0 <= parsed[1] < n_frames[parsed[0]]:
            raise LabelError(f"{path}: image {name!r} is not a frame of {store_name}")
        if img.get("height", h) != h or img.get("width", w) != w:
            raise LabelError(f"{path}: image {name!r} is {img.get('height')}x{img.get('width')}, the store is {h}x{w}")
        frames[img["id"]] = CocoFrame(*parsed)
    categories = {c["id"]: c.get("name") or "thin" for c in cats}
    masks: dict[CocoFrame, list[tuple[Rle, str, bool]]] = {fr: [] for fr in frames.values()}
    for ann in sorted(anns, key=lambda a: int(a["id"])):
        if ann["image_id"] not in frames:
            raise LabelError(f"{path}: annotation {ann['id']} names no image of this file ({ann['image_id']})")
        fr = frames[ann["image_id"]]
        where = f"{path}: annotation {ann['id']} ({frame_file_name(fr.shard, fr.frame)})"
        if ann["category_id"] not in categories:
            raise LabelError(f"{where}: unknown category {ann['category_id']}")
        seg = ann["segmentation"]
        try:
            rle = _rle(seg, h, w) if isinstance(seg, dict) else _polygons(seg, h, w)
        except ValueError as exc:
            raise LabelError(f"{where}: segmentation: {exc}") from None
        label = str(categories[ann["category_id"]])
        thin = label != PROPOSED_LABEL and ann.get("attributes", {}).get("thin", True) is not False
        masks[fr].append((rle, label, thin))
    for fr, items in masks.items():
        if len(items) > np.iinfo(np.uint16).max:
            raise LabelError(f"{path}: {frame_file_name(fr.shard, fr.frame)} has more instances than uint16 ids")
    return masks
