"""Round trip with labeling tools (CVAT, Label Studio) through COCO instance files.

`export_coco` writes, in the layout CVAT imports ("COCO 1.0"), ``images/<name>.png`` (the
colour image where the shard has one, else colour-mapped depth) and
``annotations/instances_default.json`` with every instance (RLE masks) and every proposal
for correction. A frame's file name encodes its shard and index: ``<shard>__f<frame>.png``.

`import_coco` reads instance masks back (compressed or uncompressed RLE, ``iscrowd`` or not,
as CVAT writes them, and polygons), matched to frames by file name (any extension, any
folder). Every annotation becomes a thin-obstacle instance labeled with its category, except
those in the ``proposed`` category (unconfirmed proposals stay proposals) and those whose
``attributes.thin`` is false. The frames named in the file get exactly the file's
instances; other frames keep theirs. The whole file is checked before anything is written,
and each shard's labels are then replaced atomically (`rewrite_labels`).
"""

from __future__ import annotations

import json
import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pycocotools.mask as mask_utils

from depthkit import viz
from depthkit.label.errors import LabelError
from depthkit.label.rewrite import rewrite_labels
from depthkit.label.weights import PROPOSED_LABEL
from depthkit.label.width import measure_width_m
from depthkit.store import format as fmt
from depthkit.store.store import Store

__all__ = ["ANNOTATIONS_FILE", "export_coco", "frame_file_name", "import_coco", "parse_frame_file_name"]

ANNOTATIONS_FILE = "annotations/instances_default.json"
_NAME = re.compile(r"^(?P<shard>.+)__f(?P<frame>\d+)(?:\.[A-Za-z0-9]+)?$")


def frame_file_name(shard_id: str, frame: int) -> str:
    return f"{shard_id}__f{frame:06d}.png"


def parse_frame_file_name(name: str) -> tuple[str, int] | None:
    """(shard id, frame) from an exported file name, or None for any other name."""
    m = _NAME.match(Path(name.replace("\\", "/")).name)
    return (m["shard"], int(m["frame"])) if m else None


def _label_of(label: str, thin: bool) -> str:
    return label if label else ("thin" if thin else "object")


def export_coco(
    store: Store,
    out_dir: str | Path,
    shard_id: str | None = None,
    *,
    on_frame: Callable[[], None] | None = None,
) -> Path:
    """Write frames and a COCO instances file for labeling; returns the JSON's path."""
    out = Path(out_dir)
    ids = store.shard_ids() if shard_id is None else [store.shard(shard_id).id]
    if not ids:
        raise LabelError(f"{store.path}: no shards to export")
    shards = [store.shard(sid) for sid in ids]
    labels = {PROPOSED_LABEL}
    for shard in shards:
        obj = shard.objects()
        labels |= {_label_of(str(lb), bool(t)) for lb, t in zip(obj["label"], obj["thin"], strict=True)}
    categories = [{"id": i + 1, "name": name, "supercategory": ""} for i, name in enumerate(sorted(labels))]
    cat_id = {c["name"]: c["id"] for c in categories}
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    h, w = store.meta.height, store.meta.width
    for shard in shards:
        obj = shard.objects()
        frame_of = obj["frame"].astype(np.int64)
        color = shard.has("color")
        for block in range(shard.n_blocks):
            names = ["depth", "valid", "instances"] + (["color"] if color else [])
            data = shard.read_block(names, block)
            for j in range(len(data["depth"])):
                f = block * fmt.FRAMES_PER_SHARD + j
                if color:
                    rgb = data["color"][j]
                else:
                    depth = data["depth"][j].astype(np.float32) * np.float32(store.meta.depth_unit_m)
                    rgb = viz.colorize_depth(depth, store.meta.max_depth_m, data["valid"][j])
                name = frame_file_name(shard.id, f)
                viz.save_png(out / "images" / name, rgb)
                image_id = len(images) + 1
                images.append({"id": image_id, "file_name": name, "height": h, "width": w})
                inst = data["instances"][j]
                for r in np.nonzero(frame_of == f)[0]:
                    k = int(obj["instance"][r])
                    m = inst == k
                    if k == 0 or not m.any():
                        continue
                    rle = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
                    thin = bool(obj["thin"][r])
                    annotations.append(
                        {
                            "id": len(annotations) + 1,
                            "image_id": image_id,
                            "category_id": cat_id[_label_of(str(obj["label"][r]), thin)],
                            "segmentation": {"size": [h, w], "counts": rle["counts"].decode("ascii")},
                            "area": int(m.sum()),
                            "bbox": [float(v) for v in mask_utils.toBbox(rle)],
                            "iscrowd": 0,
                            "attributes": {"thin": thin, "width_m": float(obj["width_m"][r])},
                        }
                    )
                if on_frame is not None:
                    on_frame()
    doc = {
        "info": {"description": f"depthkit export of {store.path}", "version": "1.0"},
        "licenses": [],
        "images": images,
        "annotations": annotations,
        "categories": categories,
    }
    path = out / ANNOTATIONS_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))
    return path


# -- import --------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Frame:
    shard: str
    frame: int


def _compressed_counts(counts: str) -> list[int]:
    """Run lengths of a COCO compressed RLE string (checked: pycocotools is not)."""
    out: list[int] = []
    data = counts.encode("ascii")
    p = 0
    while p < len(data):
        x, k, more = 0, 0, True
        while more:
            if p >= len(data):
                raise ValueError("truncated counts string")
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
        out.append(x)
    return out


Rle = dict[str, Any]  # pycocotools' compressed RLE: {"size": [h, w], "counts": bytes}


def _to_mask(rle: Rle) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # pycocotools vs numpy 2 copy keyword
        return np.asarray(mask_utils.decode(rle), dtype=bool)


def _decode(seg: Any, h: int, w: int) -> Rle:
    """A checked compressed RLE of a COCO segmentation at (h, w); ValueError says what is wrong."""
    if isinstance(seg, dict):
        size, counts = seg.get("size"), seg.get("counts")
        if not isinstance(size, list) or len(size) != 2 or [int(v) for v in size] != [h, w]:
            raise ValueError(f"mask size {size} is not the store's {[h, w]}")
        if isinstance(counts, list):
            if not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in counts):
                raise ValueError("RLE counts must be non-negative integers")
            runs = counts
            rle = mask_utils.frPyObjects({"size": [h, w], "counts": counts}, h, w)
        elif isinstance(counts, str):
            try:
                runs = _compressed_counts(counts)
            except (ValueError, UnicodeEncodeError) as exc:
                raise ValueError(f"malformed RLE ({exc})") from None
            if any(c < 0 for c in runs):
                raise ValueError("malformed RLE (negative run)")
            rle = {"size": [h, w], "counts": counts.encode("ascii")}
        else:
            raise ValueError("RLE counts must be a list or a string")
        if sum(runs) != h * w:
            raise ValueError(f"malformed RLE: runs cover {sum(runs)} pixels, the image has {h * w}")
        return dict(rle)
    if isinstance(seg, list):
        polys = [p for p in seg if isinstance(p, list)]
        if not polys or len(polys) != len(seg):
            raise ValueError("segmentation must be RLE or a list of polygons")
        for p in polys:
            if len(p) < 6 or len(p) % 2 or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in p):
                raise ValueError("a polygon needs at least 3 (x, y) points")
        rles = mask_utils.frPyObjects([[float(v) for v in p] for p in polys], h, w)
        return dict(mask_utils.merge(rles))
    raise ValueError("segmentation must be RLE or a list of polygons")


def _load(json_path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(json_path.read_text())
    except FileNotFoundError:
        raise LabelError(f"{json_path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LabelError(f"{json_path}: not a readable COCO JSON file ({exc})") from None
    if not isinstance(doc, dict) or not all(isinstance(doc.get(k), list) for k in ("images", "annotations")):
        raise LabelError(f"{json_path}: not a COCO instances file (needs 'images' and 'annotations' lists)")
    return doc


def import_coco(store: Store, json_path: str | Path) -> dict[str, int]:
    """Replace the labels of the frames named in a COCO file; returns instances per shard."""
    path = Path(json_path)
    store.require_writable()
    doc = _load(path)
    h, w = store.meta.height, store.meta.width
    known = set(store.shard_ids())
    n_frames = {sid: store.shard(sid).n_frames for sid in known}
    frames: dict[Any, _Frame] = {}
    for img in doc["images"]:
        if not isinstance(img, dict) or "id" not in img or not isinstance(img.get("file_name"), str):
            raise LabelError(f"{path}: an image entry lacks 'id' or 'file_name'")
        name = img["file_name"]
        parsed = parse_frame_file_name(name)
        if parsed is None or parsed[0] not in known or not 0 <= parsed[1] < n_frames[parsed[0]]:
            raise LabelError(f"{path}: image {name!r} is not a frame of {store.path}")
        if ("height" in img and img["height"] != h) or ("width" in img and img["width"] != w):
            raise LabelError(f"{path}: image {name!r} is {img.get('height')}x{img.get('width')}, the store is {h}x{w}")
        frames[img["id"]] = _Frame(*parsed)
    categories: dict[Any, str] = {}
    for cat in doc.get("categories", []):
        if isinstance(cat, dict) and "id" in cat:
            categories[cat["id"]] = str(cat.get("name", "")) or "thin"
    masks: dict[_Frame, list[tuple[Rle, str, bool]]] = {fr: [] for fr in frames.values()}
    anns = sorted(doc["annotations"], key=lambda a: a.get("id", 0) if isinstance(a, dict) else 0)
    for ann in anns:
        if not isinstance(ann, dict) or ann.get("image_id") not in frames:
            ident = ann.get("id") if isinstance(ann, dict) else ann
            raise LabelError(f"{path}: annotation {ident} names no image of this file")
        fr = frames[ann["image_id"]]
        where = f"{path}: annotation {ann.get('id')} ({frame_file_name(fr.shard, fr.frame)})"
        if ann.get("category_id") not in categories:
            raise LabelError(f"{where}: unknown category {ann.get('category_id')}")
        try:
            m = _decode(ann.get("segmentation"), h, w)
        except (ValueError, TypeError) as exc:
            raise LabelError(f"{where}: {exc}") from None
        label = categories[ann["category_id"]]
        found = ann.get("attributes")
        attrs: dict[str, Any] = found if isinstance(found, dict) else {}
        thin = label != PROPOSED_LABEL and attrs.get("thin", True) is not False
        masks[fr].append((m, label, thin))
    by_shard: dict[str, dict[int, list[tuple[Rle, str, bool]]]] = {}
    for fr, items in masks.items():
        if len(items) > np.iinfo(np.uint16).max:
            raise LabelError(f"{path}: {frame_file_name(fr.shard, fr.frame)} has more instances than uint16 ids")
        by_shard.setdefault(fr.shard, {})[fr.frame] = items
    done: dict[str, int] = {}
    for sid, per_frame in sorted(by_shard.items()):
        done[sid] = _replace_frames(store, sid, per_frame)
    return done


def _replace_frames(store: Store, sid: str, per_frame: dict[int, list[tuple[Rle, str, bool]]]) -> int:
    """Give the frames in `per_frame` exactly those instances (ids 1..n in file order)."""
    shard = store.shard(sid)
    obj = shard.objects()
    keep = ~np.isin(obj["frame"], np.fromiter(per_frame, dtype=np.int64))
    rows: dict[str, list[Any]] = {c: list(np.asarray(v)[keep]) for c, v in obj.items()}
    fx = shard.intrinsics.fx
    per = fmt.FRAMES_PER_SHARD
    added = [0]

    def relabel(block: int, inst: np.ndarray) -> np.ndarray:
        lo = block * per
        todo = [f for f in range(lo, lo + len(inst)) if f in per_frame]
        if not todo:
            return inst
        inst = inst.copy()
        data = shard.read(["depth", "valid"], lo, lo + len(inst))
        depth = data["depth"].astype(np.float32) * np.float32(store.meta.depth_unit_m)
        for f in todo:
            items = per_frame[f]
            new = np.zeros(inst.shape[1:], np.uint16)
            for k, (rle, _, _) in enumerate(items, start=1):
                new[_to_mask(rle) & data["valid"][f - lo]] = k
            inst[f - lo] = new
            counts = np.bincount(new.ravel(), minlength=len(items) + 1)
            for k, (_, label, thin) in enumerate(items, start=1):
                if counts[k] == 0:
                    continue
                rows["frame"].append(f)
                rows["instance"].append(k)
                rows["pixels"].append(int(counts[k]))
                rows["width_m"].append(measure_width_m(new == k, depth[f - lo], fx, max_depth_m=store.meta.max_depth_m))
                rows["thin"].append(thin)
                rows["label"].append(label)
                added[0] += 1
        return inst

    def table() -> dict[str, list[Any]]:
        order = np.lexsort((np.asarray(rows["instance"], np.int64), np.asarray(rows["frame"], np.int64)))
        return {c: [v[i] for i in order] for c, v in rows.items()}

    rewrite_labels(store, sid, objects=table, instances=relabel)
    return added[0]
