"""Property-based fuzzing of the COCO reader: whatever the file holds, `read_coco` returns
masks pycocotools decodes at the store's size, or raises one `LabelError` line naming the
file; never another exception, a crash inside pycocotools or a runaway allocation.
Bounded to a few seconds (example counts below); the corpus of known bad fields is
tests/label/test_coco_read.py."""

from __future__ import annotations

import copy
import json
import warnings
from pathlib import Path
from typing import Any

import pycocotools.mask as mask_utils
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from depthkit.label import LabelError
from depthkit.label.coco_read import read_coco
from tests.label.test_coco_read import FRAMES, H, W, good_doc

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None)

nasty_numbers = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([0, 1, -1, H, W, H * W, 2**31, 2**32, 2**40, 2**63, 2**64]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e308, -1e308, 1e8, float("nan"), float("inf"), 0.5, -0.0]),
)
scalars = st.one_of(st.none(), st.booleans(), nasty_numbers, st.text(max_size=8))
values = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=5), inner, max_size=4),
    max_leaves=12,
)


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every place in `doc` a value sits (dict keys and list positions)."""
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*prefix, i))
    return out


def _mutated(doc: dict[str, Any], data: st.DataObject, n: int) -> Any:
    doc = copy.deepcopy(doc)
    for _ in range(n):
        places = _paths(doc)
        where = data.draw(st.sampled_from(places[1:] or places))
        parent: Any = doc
        for k in where[:-1]:
            parent = parent[k]
        if data.draw(st.booleans()) and isinstance(parent, dict):
            parent.pop(where[-1], None)  # a missing field
        else:
            parent[where[-1]] = data.draw(values)
    return doc


def _check(path: Path) -> None:
    try:
        masks = read_coco(path, (H, W), FRAMES, "store")
    except LabelError as exc:
        text = str(exc)
        assert text.startswith(f"{path}: ") and "\n" not in text and len(text) < 400, text
        return
    for items in masks.values():
        for rle, label, thin in items:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                m = mask_utils.decode(rle)
            assert m.shape == (H, W) and isinstance(label, str) and isinstance(thin, bool)


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@FUZZ
@given(data=st.data(), n=st.integers(1, 3))
def test_mutated_fields(folder: Path, data: st.DataObject, n: int) -> None:
    path = folder / "mutated.json"
    path.write_text(json.dumps(_mutated(good_doc(), data, n)))
    _check(path)


@FUZZ
@given(
    counts=st.one_of(
        st.lists(st.integers(min_value=-5, max_value=2**41), max_size=8),
        st.lists(st.integers(min_value=0, max_value=H * W), max_size=8).map(lambda c: [*c, max(H * W - sum(c), 0)]),
        st.text(alphabet=[chr(c) for c in range(40, 120)], max_size=24),
    ),
    size=st.one_of(st.just([H, W]), st.lists(nasty_numbers, max_size=3)),
)
def test_rle_masks(folder: Path, counts: Any, size: Any) -> None:
    doc = good_doc()
    doc["annotations"][0]["segmentation"] = {"size": size, "counts": counts}
    path = folder / "rle.json"
    path.write_text(json.dumps(doc))
    _check(path)
    if isinstance(counts, list) and size == [H, W] and all(0 <= c < 2**32 for c in counts) and sum(counts) == H * W:
        masks = read_coco(path, (H, W), FRAMES, "store")  # exactly the runs given: accepted, decoded as given
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            m = mask_utils.decode(next(iter(masks.values()))[0][0]).ravel(order="F")
        assert int(m.sum()) == sum(counts[1::2])


@FUZZ
@given(polygon=st.lists(nasty_numbers, min_size=0, max_size=14))
def test_polygons(folder: Path, polygon: list[Any]) -> None:
    doc = good_doc()
    doc["annotations"][2]["segmentation"] = [polygon]
    path = folder / "poly.json"
    path.write_text(json.dumps(doc))
    _check(path)


@FUZZ
@given(raw=st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_arbitrary_bytes(folder: Path, raw: bytes) -> None:
    path = folder / "bytes.json"
    path.write_bytes(raw)
    _check(path)
