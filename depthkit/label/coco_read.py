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
import math
import os
import re
import reprlib
import stat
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
    "DEFAULT_MAX_JSON_BYTES",
    "MAX_JSON_DEPTH",
    "CocoFrame",
    "Rle",
    "check_nesting",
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
# CVAT's and Label Studio's COCO files of 100k frames with polygons are a few hundred MB.
DEFAULT_MAX_JSON_BYTES = 512_000_000
MAX_JSON_DEPTH = 8  # COCO needs 5; a few to spare for tools' extra fields
_BYTES_PER_CONTAINER = 16  # COCO has about one list or object per 30 bytes or fewer
_CONTAINER_BASE = 4096  # a small file may be mostly brackets ('{"images": [], ...}')
_SCAN_BLOCK = 1 << 18  # bytes scanned at once: a few MB of work arrays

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


def _read_capped(path: Path, max_bytes: int) -> bytes:
    """The file's bytes; refused before reading if it is no regular file or over `max_bytes`.

    Opened without blocking and checked on the open descriptor, so a fifo or a device
    (``/dev/zero`` never ends) is refused instead of read, and a file that grows after the
    check is still read no further than the cap.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise LabelError(f"{path}: no such file") from None
    except OSError as exc:
        raise LabelError(f"{path}: not a readable COCO JSON file ({exc.strerror or exc})") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise LabelError(f"{path}: not a regular file (a folder, device or pipe); give the COCO JSON file")
    with os.fdopen(fd, "rb") as fh:
        if st.st_size > max_bytes:
            raise LabelError(f"{path}: is {_mb(st.st_size)}, more than the {_mb(max_bytes)} allowed (--max-json-mb)")
        try:
            data = fh.read(st.st_size + 1)  # one more: a file that grew is noticed, not read on
        except OSError as exc:
            raise LabelError(f"{path}: not a readable COCO JSON file ({exc.strerror or exc})") from None
    if len(data) > st.st_size:
        raise LabelError(f"{path}: grew while being read; import it once the labeling tool has written it")
    return data


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 100_000 else f"{n} bytes"


def check_nesting(data: bytes, path: Path, *, max_depth: int = MAX_JSON_DEPTH) -> None:
    """Refuse JSON nested deeper than `max_depth` or denser in lists and objects than COCO is.

    Parsed JSON takes 50-200 bytes per list or object, so ``[[[[0]]]]`` repeated turns
    200 MB into more than 8 GB. COCO needs depth 5 (top object, annotations, annotation,
    segmentation, polygon) and at most about one container per 30 bytes (an annotation is
    a few of them in a hundred bytes or more). Counted on the bytes, strings skipped, in
    blocks, before anything is parsed.
    """
    arr = np.frombuffer(data, np.uint8)
    in_string, backslashes, depth, containers = 0, 0, 0, 0
    allowed = _CONTAINER_BASE + len(data) // _BYTES_PER_CONTAINER
    for lo in range(0, len(arr), _SCAN_BLOCK):
        b = arr[lo : lo + _SCAN_BLOCK]
        n = len(b)
        quotes, backslashes = _real_quotes(b, backslashes)
        inside = (np.cumsum(quotes, dtype=np.int32) + in_string) & 1 == 1
        outside = ~inside & ~quotes
        opens = outside & ((b == 91) | (b == 123))
        closes = outside & ((b == 93) | (b == 125))
        level = np.cumsum(opens.view(np.int8) - closes.view(np.int8), dtype=np.int32) + depth
        if int(level.max()) > max_depth:
            at = lo + int(np.argmax(level > max_depth))
            raise LabelError(
                f"{path}: not a readable COCO JSON file (lists and objects nested deeper than {max_depth}, "
                f"at byte {at})"
            )
        containers += int(np.count_nonzero(opens))
        if containers > allowed:
            raise LabelError(
                f"{path}: not a readable COCO JSON file ({containers} lists and objects in the first "
                f"{lo + n} bytes, more than one per {_BYTES_PER_CONTAINER} bytes as labeling tools write)"
            )
        depth = int(level[-1])
        in_string = (in_string + int(np.count_nonzero(quotes))) & 1


def _real_quotes(b: np.ndarray, backslashes: int) -> tuple[np.ndarray, int]:
    """Where `b` has quotes that are not escaped (after an odd run of backslashes, which may
    begin `backslashes` bytes before the block), and the run of backslashes `b` ends with."""
    quotes = b == 34
    is_bs = b == 92
    if not is_bs.any():  # the common case: no escapes in this block
        if backslashes % 2 and quotes[0]:
            quotes[0] = False
        return quotes, 0
    idx = np.arange(len(b), dtype=np.int64)
    last_other = np.maximum.accumulate(np.where(is_bs, -1, idx))
    run_before = np.empty(len(b), np.int64)
    run_before[0] = backslashes
    prev = last_other[:-1]
    run_before[1:] = np.where(prev < 0, idx[1:] + backslashes, idx[1:] - 1 - prev)
    quotes &= run_before % 2 == 0
    ends = backslashes + len(b) if last_other[-1] < 0 else len(b) - 1 - int(last_other[-1])
    return quotes, ends


class _Constants:
    """`json.loads` hook that keeps NaN / Infinity as floats but notes that the file had one."""

    def __init__(self) -> None:
        self.seen: str | None = None

    def __call__(self, literal: str) -> float:
        self.seen = self.seen or literal
        return float(literal)


def _first_non_finite(node: Any, where: list[Any]) -> list[Any] | None:
    """The path to the first NaN or infinite number in `node`, or None."""
    if isinstance(node, float):
        return where if not math.isfinite(node) else None
    if isinstance(node, dict):
        items: Any = node.items()
    elif isinstance(node, list):
        items = enumerate(node)
    else:
        return None
    for k, v in items:
        found = _first_non_finite(v, [*where, k])
        if found is not None:
            return found
    return None


def _refuse_non_finite(doc: Any, path: Path) -> None:
    """One line naming where a NaN or infinity is (the annotation by id where it is in one)."""
    where = _first_non_finite(doc, []) or []
    value = doc
    for k in where:
        value = value[k]
    shown = json.dumps(value)
    anns = doc.get("annotations") if isinstance(doc, dict) else None
    if len(where) >= 3 and where[0] == "annotations" and isinstance(anns, list) and isinstance(anns[where[1]], dict):
        ann_id = anns[where[1]].get("id", f"#{where[1]}")
        field = _field(where[2:])
        raise LabelError(f"{path}: annotation {ann_id}: {field} is {shown} (not finite: JSON has no NaN or Infinity)")
    raise LabelError(f"{path}: {_field(where)} is {shown} (not finite: JSON has no NaN or Infinity)")


def _load_json(path: Path, max_bytes: int = DEFAULT_MAX_JSON_BYTES) -> Any:
    data = _read_capped(path, max_bytes)
    check_nesting(data, path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise LabelError(f"{path}: not a readable COCO JSON file ({exc})") from None
    constants = _Constants()
    try:
        doc = json.loads(text, parse_constant=constants)
    except RecursionError:
        raise LabelError(f"{path}: not a readable COCO JSON file (nested too deeply)") from None
    except ValueError as exc:  # JSONDecodeError, integers of more than 4300 digits
        raise LabelError(f"{path}: not a readable COCO JSON file ({exc})") from None
    if constants.seen is not None:
        _refuse_non_finite(doc, path)
    return doc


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
    at = list(error.absolute_path)
    if len(at) > 2 and at[0] == "annotations" and at[2] == "attributes":  # named by the annotation's id
        where = f"annotation {doc['annotations'][at[1]].get('id')}: {_field(at[2:])}"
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
    json_path: str | Path,
    shape: tuple[int, int],
    n_frames: dict[str, int],
    store_name: str,
    *,
    max_bytes: int = DEFAULT_MAX_JSON_BYTES,
) -> dict[CocoFrame, list[tuple[Rle, str, bool]]]:
    """The file's masks per frame (label, thin) for a store of frames `shape` holding the
    shards `n_frames` (id -> frames); `LabelError` on the first field that is wrong.

    A file over `max_bytes`, or no regular file, is refused before it is read."""
    path = Path(json_path)
    h, w = shape
    doc = _load_json(path, max_bytes)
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
