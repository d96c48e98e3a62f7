"""Deterministic train/val splits stored in the store, stable as shards are added.

Default: whole sequences go to one side (neighbouring frames of one recording are
near-duplicates, so a frame-level split leaks), balanced per source kind and
labeled/unlabeled as far as sequence sizes allow. A split is kept under
``splits/<name>`` in the store: its parameters and the side of every sequence known when
it was made. Sequences ingested later are assigned by a hash of (seed, sequence), so
existing assignments never move.
"""

from __future__ import annotations

import hashlib
import warnings
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, cast

import numpy as np
import zarr

from depthkit import __version__
from depthkit.data.errors import DataError
from depthkit.store import format as fmt
from depthkit.store.schema import validate
from depthkit.store.shard import Shard
from depthkit.store.store import Store, utc_now

__all__ = ["Side", "Split", "load_split", "make_split", "split_names", "split_table", "split_warnings"]

Side = Literal["train", "val"]


def _unit_hash(*parts: object) -> float:
    digest = hashlib.sha256("\x1f".join(map(str, parts)).encode()).digest()
    return int.from_bytes(digest[:8], "little") / 2**64


def _stratum(shard: Shard) -> tuple[str, bool]:
    return shard.kind, shard.labeled_frames() > 0


@dataclass(frozen=True)
class Split:
    name: str
    val: float
    seed: int
    by: Literal["sequence", "frame"]
    sequences: dict[str, Side] = field(default_factory=dict)

    def side_of_sequence(self, sequence: str) -> Side:
        known = self.sequences.get(sequence)
        if known is not None:
            return known
        return "val" if _unit_hash(self.seed, sequence) < self.val else "train"

    def frames(self, store: Store, side: Side) -> list[tuple[str, np.ndarray]]:
        """(shard id, frame indices) of `side`, in store order."""
        out: list[tuple[str, np.ndarray]] = []
        for shard in store.shards():
            keep = self.shard_frames(shard, side)
            if keep.size:
                out.append((shard.id, keep))
        return out

    def shard_frames(self, shard: Shard, side: Side) -> np.ndarray:
        """The frame indices of `shard` on `side` (empty when none are)."""
        if self.by == "sequence":
            on_side = self.side_of_sequence(shard.sequence) == side
            return np.arange(shard.n_frames if on_side else 0, dtype=np.int64)
        keep = [i for i in range(shard.n_frames) if (_unit_hash(self.seed, shard.id, i) < self.val) == (side == "val")]
        return np.asarray(keep, dtype=np.int64)

    def to_attrs(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "val": self.val,
            "seed": self.seed,
            "by": self.by,
            "sequences": self.sequences,
            "created": utc_now(),
            "depthkit_version": __version__,
        }


def _official_side(shard: Shard) -> Side | None:
    """NYU's official split for a scene shard, when the ingester kept it."""
    official = shard.extra.get("official_split")
    if not isinstance(official, dict):
        return None
    n_train = len(official.get("train", []))
    n_test = len(official.get("test", []))
    if n_train == n_test == 0:
        return None
    return "train" if n_train >= n_test else "val"


def _balance(
    seqs: list[str], sizes: dict[str, int], strata: dict[str, tuple[str, bool]], val: float, seed: int
) -> dict[str, Side]:
    """Largest sequences first, each to the side that keeps val closest to its target ratio
    overall, per source kind and per (kind, labeled) stratum, each relative to its size."""

    def groups(seq: str) -> list[object]:
        kind, labeled = strata[seq]
        return ["all", kind, (kind, labeled)]

    importance = (4.0, 2.0, 1.0)  # the overall ratio first, then per kind, then labeled/unlabeled

    totals: dict[object, int] = defaultdict(int)
    for seq in seqs:
        for g in groups(seq):
            totals[g] += sizes[seq]
    in_val: dict[object, int] = defaultdict(int)
    out: dict[str, Side] = {}
    for seq in sorted(seqs, key=lambda x: (-sizes[x], _unit_hash(seed, x))):
        gs = groups(seq)

        def cost(add: int, gs: list[object] = gs) -> float:
            return sum(
                wt * abs(in_val[g] + add - val * totals[g]) / totals[g] for wt, g in zip(importance, gs, strict=True)
            )

        side: Side = "val" if cost(sizes[seq]) < cost(0) else "train"
        out[seq] = side
        if side == "val":
            for g in gs:
                in_val[g] += sizes[seq]
    return out


def make_split(
    store: Store,
    *,
    name: str = "default",
    val: float = 0.2,
    seed: int = 0,
    by: Literal["sequence", "frame"] = "sequence",
    use_official: bool = True,
    replace: bool = False,
    on_shard: Callable[[str], None] | None = None,
) -> Split:
    """Assign every sequence (or frame) to train or val and keep the split in the store.

    An existing split of the same name is kept unless `replace`: exports and trainings refer
    to splits by name, so a silent reassignment would change what they read. `on_shard` is
    called with each shard id as it is read (by sequence only; by frame no shard is read).
    """
    store.require_writable()
    if not 0.0 < val < 1.0:
        raise DataError(f"{store.path}: --val must be between 0 and 1, got {val}")
    if by not in ("sequence", "frame"):
        raise DataError(f"{store.path}: --by must be 'sequence' or 'frame', got {by!r}")
    if not name or "/" in name:
        raise DataError(f"{store.path}: invalid split name {name!r}")
    if name in split_names(store) and not replace:
        raise DataError(
            f"{store.path}/{fmt.SPLITS}/{name}: a split of that name exists; pass --replace to make it anew "
            "or --name for another"
        )
    sequences: dict[str, Side] = {}
    if by == "sequence":
        sizes: dict[str, int] = defaultdict(int)
        strata: dict[str, tuple[str, bool]] = {}
        official: dict[str, Side] = {}
        for shard in store.shards():
            sizes[shard.sequence] += shard.n_frames
            strata.setdefault(shard.sequence, _stratum(shard))
            side = _official_side(shard) if use_official else None
            if side is not None:
                official[shard.sequence] = side
            if on_shard is not None:
                on_shard(shard.id)
        sequences.update(official)
        free = [seq for seq in strata if seq not in official]
        sequences.update(_balance(free, sizes, strata, val, seed))
    split = Split(name=name, val=val, seed=seed, by=by, sequences=sequences)
    attrs = split.to_attrs()
    validate(attrs, "store.schema.json", "split", f"{store.path}/{fmt.SPLITS}/{name}")
    root = store.group
    splits = root.require_group(fmt.SPLITS)
    splits.create_group(name, overwrite=True, attributes={fmt.ATTRS_KEY: attrs})
    return split


def split_names(store: Store) -> list[str]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # .staging is not a zarr node
        if fmt.SPLITS not in set(store.group.group_keys()):
            return []
    grp = store.group[fmt.SPLITS]
    assert isinstance(grp, zarr.Group)
    return sorted(grp.group_keys())


def load_split(store: Store, name: str) -> Split:
    if name not in split_names(store):
        known = ", ".join(split_names(store)) or "none; run 'depthkit split STORE'"
        raise DataError(f"{store.path}: no split {name!r} (known: {known})")
    grp = store.group[f"{fmt.SPLITS}/{name}"]
    attrs = dict(cast(dict[str, Any], grp.attrs.get(fmt.ATTRS_KEY, {})))
    validate(attrs, "store.schema.json", "split", f"{store.path}/{fmt.SPLITS}/{name}")
    return Split(
        name=attrs["name"],
        val=float(attrs["val"]),
        seed=int(attrs["seed"]),
        by=attrs["by"],
        sequences=dict(attrs["sequences"]),
    )


def split_table(store: Store, split: Split, on_shard: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Frames per side per source kind, labeled frames, and distance from the target ratio.

    `on_shard` is called with each shard id once its frames are counted.
    """
    rows: dict[str, dict[str, Any]] = {}
    sides: tuple[Side, Side] = ("train", "val")
    for shard in store.shards():
        row = rows.setdefault(
            shard.kind, {"kind": shard.kind, "train": 0, "val": 0, "train_labeled": 0, "val_labeled": 0}
        )
        obj = shard.objects()
        labeled = set(obj["frame"][obj["thin"].astype(bool)].tolist())
        for side in sides:
            frames = split.shard_frames(shard, side)
            row[side] += len(frames)
            row[f"{side}_labeled"] += len(labeled.intersection(frames.tolist()))
        if on_shard is not None:
            on_shard(shard.id)
    out = []
    for kind in sorted(rows):
        row = rows[kind]
        total = row["train"] + row["val"]
        row["val_ratio"] = round(row["val"] / total, 3) if total else 0.0
        row["off_target"] = round(row["val_ratio"] - split.val, 3)
        out.append(row)
    return out


def split_warnings(split: Split, table: list[dict[str, Any]]) -> list[str]:
    """One line per source kind of `table` that has no frames on one side of `split`.

    A kind with no validation frames is never validated on (its ``off`` in the table says
    so only as a number); too few sequences of it for the fraction is the usual cause.
    """
    unit = "sequences" if split.by == "sequence" else "frames"
    out = []
    for row in table:
        for side, other in (("val", "train"), ("train", "val")):
            if row[side] == 0 and row[other] > 0:
                what = "validation" if side == "val" else "training"
                out.append(
                    f"split {split.name!r}: source kind {row['kind']!r} has no {what} frames "
                    f"(all {row[other]} are in {other}); add {unit} of that kind or choose a different --val"
                )
    return out
