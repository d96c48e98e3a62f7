"""What checking a COCO file costs before `label import` hands it to pycocotools.

A CVAT-style file for a 270x480 store: N images, each with uncompressed RLE masks (rods and
boxes, CVAT's ``iscrowd`` export), compressed RLE and polygons. Prints, side by side:

- baseline: ``json.load`` and pycocotools building every mask (what import did unchecked),
- checked: `depthkit.label.coco_read.read_coco` (schema on the file with long number lists
  cut short after a plain check of every item, numeric checks, then the same masks),
- whole schema: jsonschema on the file as it is (why long lists are cut short first).

Usage: python bench/coco_import.py [--images 200] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pycocotools.mask as mask_utils

from depthkit.label.coco_read import COCO_SCHEMA, read_coco
from depthkit.store.schema import load_schema

H, W = 270, 480


def cvat_file(n_images: int, rng: np.random.Generator) -> dict[str, Any]:
    images: list[dict[str, Any]] = []
    anns: list[dict[str, Any]] = []
    for i in range(n_images):
        images.append({"id": i + 1, "file_name": f"rec__f{i:06d}.png", "height": H, "width": W})
        for k in range(4):
            m = np.zeros((H, W), np.uint8)
            if k == 0:  # a rod, top to bottom: one run per column it crosses
                x = int(rng.integers(0, W - 4))
                m[:, x : x + int(rng.integers(1, 4))] = 1
            else:  # a box
                y, x = int(rng.integers(0, H - 60)), int(rng.integers(0, W - 80))
                m[y : y + int(rng.integers(10, 60)), x : x + int(rng.integers(10, 80))] = 1
            flat = m.ravel(order="F")
            bounds = np.concatenate([[0], np.flatnonzero(np.diff(flat)) + 1, [flat.size]])
            runs = np.diff(bounds).tolist() if flat[0] == 0 else [0, *np.diff(bounds).tolist()]
            if k == 3:
                seg: Any = mask_utils.encode(np.asfortranarray(m))
                seg = {"size": [H, W], "counts": seg["counts"].decode("ascii")}
            elif k == 2:
                ys, xs = np.nonzero(m)
                x0, x1, y0, y1 = float(xs.min()), float(xs.max()), float(ys.min()), float(ys.max())
                seg = [[x0, y0, x1, y0, x1, y1, x0, y1]]
            else:
                seg = {"size": [H, W], "counts": runs}
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": 1, "segmentation": seg, "iscrowd": 1})
    return {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "wire"}]}


def unchecked(path: Path) -> int:
    doc = json.loads(path.read_text())
    n = 0
    for ann in doc["annotations"]:
        seg = ann["segmentation"]
        if isinstance(seg, list):
            mask_utils.merge(mask_utils.frPyObjects(seg, H, W))
        elif isinstance(seg["counts"], list):
            mask_utils.frPyObjects(seg, H, W)
        n += 1
    return n


def checked(path: Path, n_images: int) -> int:
    masks = read_coco(path, (H, W), {"rec": n_images}, "store")
    return sum(len(v) for v in masks.values())


def whole_schema(path: Path) -> int:
    doc = json.loads(path.read_text())
    validator = jsonschema.Draft202012Validator(load_schema(COCO_SCHEMA))
    return len(list(validator.iter_errors(doc)))


def best(fn: Any, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    doc = cvat_file(args.images, np.random.default_rng(0))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "instances_default.json"
        path.write_text(json.dumps(doc))
        numbers = sum(
            len(a["segmentation"]["counts"]) if isinstance(a["segmentation"], dict) else 8 for a in doc["annotations"]
        )
        print(
            f"{args.images} images, {len(doc['annotations'])} annotations, "
            f"{numbers} RLE counts/coordinates, {path.stat().st_size / 1e6:.1f} MB"
        )
        assert checked(path, args.images) == unchecked(path)
        t_base = best(lambda: unchecked(path), args.repeat)
        t_checked = best(lambda: checked(path, args.images), args.repeat)
        t_whole = best(lambda: whole_schema(path), 1)
        print(f"{'':24s}{'seconds':>10s}{'x baseline':>12s}")
        print(f"{'baseline (unchecked)':24s}{t_base:10.3f}{1.0:12.2f}")
        print(f"{'checked (read_coco)':24s}{t_checked:10.3f}{t_checked / t_base:12.2f}")
        print(f"{'whole-file schema only':24s}{t_whole:10.3f}{t_whole / t_base:12.2f}")


if __name__ == "__main__":
    main()
