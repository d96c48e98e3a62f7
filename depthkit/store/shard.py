"""One committed shard of a store: its attributes at hand, its arrays opened lazily and
checked (dtype, shape, block digests) on first use."""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from typing import Any, Protocol, cast

import numpy as np
import zarr
from zarr.core.sync import sync

from depthkit.errors import CorruptDataError, StoreError
from depthkit.geometry import Intrinsics
from depthkit.store import format as fmt
from depthkit.store.blocks import EncodedBlock, read_encoded_block, read_frames
from depthkit.store.digests import place, verify_blocks
from depthkit.store.members import child_names, native_dtype, open_member, shape_problem
from depthkit.store.metadata import ShardAttrs, StoreMeta, folder_bytes, is_local, local_path
from depthkit.store.schema import validate

__all__ = ["Shard", "StoreView", "depthkit_attrs"]


class StoreView(Protocol):
    """What a shard needs of its store (a `depthkit.store.Store`): where it is and its frame format."""

    path: str
    meta: StoreMeta
    group: zarr.Group


def depthkit_attrs(group: zarr.Group) -> dict[str, Any]:
    """The depthkit attributes of `group` (zarr types them as any JSON value), empty if absent."""
    return cast(dict[str, Any], group.attrs.get(fmt.ATTRS_KEY, {}))


class Shard(ShardAttrs):
    """One committed shard: attributes at hand, arrays opened on first use."""

    def __init__(self, store: StoreView, shard_id: str, group: zarr.Group, root: str = fmt.SHARDS) -> None:
        self.store = store
        self.id = shard_id
        self.root = root
        self._group = group
        attrs = dict(depthkit_attrs(group))
        validate(attrs, "store.schema.json", "shard", f"{store.path}/{root}/{shard_id}")
        self.attrs: dict[str, Any] = attrs
        self._opened: dict[str, zarr.Array] = {}  # arrays checked against the attributes
        self._verified: set[tuple[str, int]] = set()  # (array, block) whose digest matched

    @property
    def digests(self) -> dict[str, list[str]]:
        """Per array path, the digest of each block recorded at commit (see `depthkit.store.digests`)."""
        return cast(dict[str, list[str]], self.attrs.get(fmt.DIGESTS, {}))

    @property
    def label(self) -> str:
        """How errors name the shard: store path, root and id."""
        return f"{self.store.path}/{self.root}/{self.id}"

    def __repr__(self) -> str:
        return f"Shard({self.id!r}, kind={self.kind!r}, n_frames={self.n_frames})"

    @property
    def sha256(self) -> str:
        return str(self.attrs["source"]["sha256"])

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics.from_dict(self.attrs["intrinsics"])

    @property
    def extra(self) -> dict[str, Any]:
        return dict(self.attrs.get("extra", {}))

    def has(self, name: str) -> bool:
        """Whether the shard holds array `name`, or its digests say it should (then reading it fails)."""
        return name in self._array_names or name in self.digests

    @cached_property
    def _members(self) -> dict[str, zarr.Array | zarr.Group]:
        found = {}
        for name in child_names(self._group):
            member = open_member(self._group, name, self.label)
            if member is not None:
                found[name] = member
        return found

    @cached_property
    def _array_names(self) -> frozenset[str]:
        return frozenset(name for name, m in self._members.items() if isinstance(m, zarr.Array))

    def stored_arrays(self) -> list[str]:
        """Paths of every array the shard holds, the objects table's columns as ``objects/<column>``."""
        names = []
        for name, member in self._members.items():
            if isinstance(member, zarr.Array):
                names.append(name)
                continue
            for column in child_names(member):
                if isinstance(open_member(member, column, self.where(name)), zarr.Array):
                    names.append(f"{name}/{column}")
        return sorted(names)

    @property
    def array_names(self) -> frozenset[str]:
        """Names of the shard's arrays (the objects table's columns are under ``objects/``)."""
        return self._array_names

    def array(self, name: str, *, checked: bool = True) -> zarr.Array:
        """The lazily opened zarr array `name` (``depth``, ``valid``, ...).

        Checked (the default), its dtype and shape must be what the format and the shard's
        ``n_frames`` say, else a `StoreError` naming the shard: a reader never gets frames
        beyond the arrays, silently fewer, or one array's bytes read as another's.
        """
        opened = self._opened.get(name)
        if opened is not None:
            return opened
        if name not in self._array_names:
            if name in self.digests:
                raise CorruptDataError(f"{self.label}: array {name} is missing (its digests are recorded)")
            raise StoreError(f"{self.label}: has no array {name!r}")
        arr = self._members[name]
        assert isinstance(arr, zarr.Array)
        if not checked:
            return arr
        problem = shape_problem(name, arr, self.n_frames, self.store.meta.height, self.store.meta.width)
        if problem is not None:
            raise StoreError(f"{self.label}: {problem}; 'depthkit check' lists all problems")
        self._opened[name] = arr
        return arr

    def verify(self, name: str, blocks: Sequence[int] | None = None) -> None:
        """Check the digests of `blocks` (default: all) of array `name`, each block once per shard object.

        A `CorruptDataError` names shard and array where a file was swapped, replaced or deleted.
        """
        expected = self.digests.get(name)
        if expected is None:
            raise CorruptDataError(f"{self.where(name)}: has no digest (added to the shard after its commit?)")
        arr = self.array(name, checked=False) if "/" not in name else self._column(name)
        todo = [b for b in (range(len(expected)) if blocks is None else blocks) if (name, b) not in self._verified]
        if todo:
            verify_blocks(arr, place(self.root, self.id, name), self.where(name), expected, todo)
            self._verified.update((name, b) for b in todo)

    def _column(self, path: str) -> zarr.Array:
        group, _, column = path.partition("/")
        table = self._members.get(group)
        member = open_member(table, column, self.where(group)) if isinstance(table, zarr.Group) else None
        if not isinstance(member, zarr.Array):
            raise CorruptDataError(f"{self.where(path)}: is missing (its digests are recorded)")
        return member

    def _blocks(self, name: str, start: int, stop: int) -> list[int] | None:
        arr = self.array(name)
        if arr.shards is None or stop <= start:
            return None if stop > start else []
        return list(range(start // arr.shards[0], (stop - 1) // arr.shards[0] + 1))

    def _digest(self, name: str, block: int) -> tuple[str, str] | None:
        """(place, expected digest) of one block, for a reader that fetches the block whole."""
        expected = self.digests.get(name)
        if expected is None:
            raise CorruptDataError(f"{self.where(name)}: has no digest (added to the shard after its commit?)")
        if (name, block) in self._verified or block >= len(expected):
            return None
        return place(self.root, self.id, name), expected[block]

    def where(self, name: str) -> str:
        """How errors name array `name` of this shard: store path, shard and array."""
        return f"{self.store.path}/{self.root}/{self.id}/{name}"

    def read(self, names: Sequence[str], start: int = 0, stop: int | None = None) -> dict[str, np.ndarray]:
        """Frames [start, stop) of the named arrays; whole zarr shards are read at once."""
        stop = self.n_frames if stop is None else stop
        out = {name: read_frames(self.array(name), start, stop, self.where(name)) for name in names}
        for name in names:  # after the read, so that damaged bytes are named by their frame first
            self.verify(name, self._blocks(name, start, stop))
        return out

    def read_block(self, names: Sequence[str], block: int) -> dict[str, np.ndarray]:
        """Frames of zarr shard `block` (frames 64*block ... at most 64*block+63), read whole."""
        return {name: self.read_encoded_block([name], block)[name].decode_all() for name in names}

    def read_encoded_block(self, names: Sequence[str], block: int) -> dict[str, EncodedBlock]:
        """Zarr shard `block` of the named arrays, frames still compressed (see `EncodedBlock`)."""
        out = {}
        for name in names:
            out[name] = read_encoded_block(self.array(name), block, self.where(name), self._digest(name, block))
            self._verified.add((name, block))
        return out

    @property
    def n_blocks(self) -> int:
        return -(-self.n_frames // fmt.FRAMES_PER_SHARD)

    def depth_m(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Depth in metres (float32), 0 where invalid."""
        raw = self.read(["depth"], start, stop)["depth"]
        return raw.astype(np.float32) * np.float32(self.store.meta.depth_unit_m)

    def objects(self, *, verify: bool = True) -> dict[str, np.ndarray]:
        """The per-(frame, instance) table as columns, their digests checked unless `verify` is False."""
        if not isinstance(self._members.get("objects"), zarr.Group):
            if any(name.startswith("objects/") for name in self.digests):
                raise CorruptDataError(f"{self.where('objects')}: is missing (its digests are recorded)")
            return {c: np.zeros(0, dtype=object if t == "str" else t) for c, t in fmt.OBJECT_COLUMNS.items()}
        out: dict[str, np.ndarray] = {}
        rows = set()
        for column, kind in fmt.OBJECT_COLUMNS.items():
            arr = self._column(f"objects/{column}")
            if arr.ndim != 1 or (kind != "str" and native_dtype(arr) != np.dtype(kind)):
                raise StoreError(
                    f"{self.where('objects/' + column)}: is {native_dtype(arr)} {arr.shape}, expected 1-d {kind}"
                )
            rows.add(arr.shape[0])
            if verify:
                self.verify(f"objects/{column}")
            out[column] = (
                read_frames(arr, 0, arr.shape[0], self.where(f"objects/{column}"))
                if arr.shape[0]
                else np.zeros(0, dtype=arr.dtype)
            )
        if len(rows) > 1:
            raise StoreError(f"{self.where('objects')}: columns differ in length ({sorted(rows)} rows)")
        return out

    def labeled_frames(self) -> int:
        """Number of frames with at least one thin-obstacle instance."""
        obj = self.objects()
        if not len(obj["frame"]):
            return 0
        return int(np.unique(obj["frame"][obj["thin"].astype(bool)]).size)

    def nbytes_stored(self) -> int:
        if not is_local(self.store.path):
            try:
                return int(sync(self.store.group.store.getsize_prefix(f"{self.root}/{self.id}")))
            except (NotImplementedError, OSError):
                return 0
        return folder_bytes(local_path(self.store.path) / self.root / self.id)
