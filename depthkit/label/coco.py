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
import math
import warnings
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pycocotools.mask as mask_utils

from depthkit import viz
from depthkit.label.coco_read import (
    DEFAULT_MAX_JSON_BYTES,
    Rle,
    frame_file_name,
    parse_frame_file_name,
    read_coco,
)
from depthkit.label.errors import LabelError
from depthkit.label.rewrite import rewrite_labels
from depthkit.label.weights import PROPOSED_LABEL
from depthkit.label.width import measure_width_m
from depthkit.outputs import output_target, write_file
from depthkit.store import format as fmt
from depthkit.store.store import Store

__all__ = ["ANNOTATIONS_FILE", "export_coco", "frame_file_name", "import_coco", "parse_frame_file_name"]

ANNOTATIONS_FILE = "annotations/instances_default.json"


def _label_of(label: str, thin: bool) -> str:
    return label if label else ("thin" if thin else "object")


def export_coco(
    store: Store,
    out_dir: str | Path,
    shard_id: str | None = None,
    *,
    frames: Mapping[str, Collection[int]] | None = None,
    on_frame: Callable[[], None] | None = None,
) -> Path:
    """Write frames and a COCO instances file for labeling; returns the JSON's path.

    `frames` (shard id -> frame indices) exports only those frames, as `label suggest` does."""
    out = Path(out_dir)
    ids = store.shard_ids() if shard_id is None else [store.shard(shard_id).id]
    if frames is not None:
        ids = [sid for sid in ids if frames.get(sid)]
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
        wanted = None if frames is None else {int(f) for f in frames[shard.id]}
        for block in range(shard.n_blocks):
            lo = block * fmt.FRAMES_PER_SHARD
            if wanted is not None and not any(lo <= f < lo + fmt.FRAMES_PER_SHARD for f in wanted):
                continue
            names = ["depth", "valid", "instances"] + (["color"] if color else [])
            data = shard.read_block(names, block)
            for j in range(len(data["depth"])):
                f = lo + j
                if wanted is not None and f not in wanted:
                    continue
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
                            "attributes": _attributes(thin, float(obj["width_m"][r])),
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
    output_target(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_file(path, json.dumps(doc, allow_nan=False).encode())
    return path


def _attributes(thin: bool, width_m: float) -> dict[str, Any]:
    """An instance's COCO attributes; a width that could not be measured (NaN) is left out,
    as JSON has no NaN and importers refuse it."""
    return {"thin": thin, "width_m": width_m} if math.isfinite(width_m) else {"thin": thin}


# -- import --------------------------------------------------------------------------------


def _to_mask(rle: Rle) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # pycocotools vs numpy 2 copy keyword
        return np.asarray(mask_utils.decode(rle), dtype=bool)


def import_coco(store: Store, json_path: str | Path, *, max_bytes: int = DEFAULT_MAX_JSON_BYTES) -> dict[str, int]:
    """Replace the labels of the frames named in a COCO file; returns instances per shard.

    A file larger than `max_bytes` is refused unread."""
    store.require_writable()
    known = store.shard_ids()
    n_frames = {sid: store.shard(sid).n_frames for sid in known}
    masks = read_coco(json_path, (store.meta.height, store.meta.width), n_frames, store.path, max_bytes=max_bytes)
    by_shard: dict[str, dict[int, list[tuple[Rle, str, bool]]]] = {}
    for fr, items in masks.items():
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
