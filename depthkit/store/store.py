"""Opening, creating and reading depthkit stores.

A store is a zarr v3 group. Readers open arrays lazily and only ever see committed
shards; writers build shards with `ShardWriter` (see ``writer.py``).
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import uuid
import warnings
import weakref
from collections.abc import Iterator, Sequence
from datetime import UTC, datetime
from functools import cached_property
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np
import zarr
from zarr.core.sync import sync

from depthkit import __version__
from depthkit.errors import CorruptDataError, StoreError, StoreNotFoundError
from depthkit.geometry import Intrinsics
from depthkit.store import format as fmt
from depthkit.store.blocks import EncodedBlock, read_encoded_block, read_frames
from depthkit.store.commit import Unfinished, create_group, ensure_group, remove_group, unfinished
from depthkit.store.digests import place, verify_blocks
from depthkit.store.location import Location, parse_location, zarr_store
from depthkit.store.members import child_names, native_dtype, open_member, shape_problem
from depthkit.store.metadata import ShardAttrs, StoreMeta, folder_bytes, meta_from_attrs, require_local_root
from depthkit.store.parking import Parked, park_name, parked_shards, recover_parked, stale_staging
from depthkit.store.schema import validate

__all__ = [
    "Parked",
    "Shard",
    "Store",
    "StoreMeta",
    "create_store",
    "open_store",
    "park_name",
    "parked_shards",
    "recover_parked",
    "writable_store",
]

Mode = Literal["r", "a"]


def utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _is_local(path: str) -> bool:
    return "://" not in path or path.startswith("file://")


def _local_path(path: str) -> Path:
    return Path(path.removeprefix("file://"))


def _depthkit_attrs(group: zarr.Group) -> dict[str, Any]:
    """The depthkit attributes of `group` (zarr types them as any JSON value), empty if absent."""
    return cast(dict[str, Any], group.attrs.get(fmt.ATTRS_KEY, {}))


class Shard(ShardAttrs):
    """One committed shard: attributes at hand, arrays opened on first use."""

    def __init__(self, store: Store, shard_id: str, group: zarr.Group, root: str = fmt.SHARDS) -> None:
        self.store = store
        self.id = shard_id
        self.root = root
        self._group = group
        attrs = dict(_depthkit_attrs(group))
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
        if not _is_local(self.store.path):
            try:
                return int(sync(self.store.group.store.getsize_prefix(f"{self.root}/{self.id}")))
            except (NotImplementedError, OSError):
                return 0
        return folder_bytes(_local_path(self.store.path) / self.root / self.id)


class Store:
    """A depthkit store. Use `open_store` / `create_store` rather than this constructor."""

    def __init__(
        self,
        path: str,
        group: zarr.Group,
        meta: StoreMeta,
        mode: Mode,
        pending: Path | None = None,
        location: Location | None = None,
    ) -> None:
        self.path = path
        self.location = location or parse_location(path)  # with the storage options it was opened with
        self.group = group
        self.meta = meta
        self.mode = mode
        # a new local store not yet on disk under its name: built in `pending`, put in place
        # by the first commit (`materialize`), so a run that commits nothing leaves no store
        self._pending = pending
        self._materialized = False
        self._created = False  # this object put the store's root in place (see `discard_if_unused`)
        if pending is not None:
            weakref.finalize(self, shutil.rmtree, pending, True)

    def __repr__(self) -> str:
        return f"Store({self.path!r}, {self.meta.height}x{self.meta.width}, shards={len(self.shard_ids())})"

    @property
    def local_path(self) -> Path:
        """The store's folder (for a store not yet materialized, the folder it is built in)."""
        if not _is_local(self.path):
            raise StoreError(f"{self.path}: operation needs a local store")
        if self._pending is not None and not self._materialized:
            return self._pending
        return _local_path(self.path)

    def materialize(self) -> None:
        """Put a store made by ``create_store(exist_ok=True)`` in place under its name, atomically.

        A fresh root (its ``zarr.json`` files only) is renamed into place; writers already
        staging in the temporary folder keep their paths and publish into the real store.
        If another process created the store meanwhile, its store is used, provided its
        geometry is ours.
        """
        if self._pending is None or self._materialized:
            return
        final = _local_path(self.path)
        skeleton = final.parent / f".{final.name}.creating.{os.getpid()}.{uuid.uuid4().hex[:12]}"
        try:
            (skeleton / fmt.SHARDS).mkdir(parents=True)
            shutil.copy2(self._pending / "zarr.json", skeleton / "zarr.json")
            shutil.copy2(self._pending / fmt.SHARDS / "zarr.json", skeleton / fmt.SHARDS / "zarr.json")
            os.rename(skeleton, final)
        except OSError as exc:
            shutil.rmtree(skeleton, ignore_errors=True)
            if not (final / "zarr.json").is_file():
                raise StoreError(f"{self.path}: cannot create the store ({exc.strerror or exc})") from None
            other = open_store(self.path, "a")  # another process created it first
            if (other.meta.height, other.meta.width, other.meta.depth_unit_m, other.meta.max_depth_m) != (
                self.meta.height,
                self.meta.width,
                self.meta.depth_unit_m,
                self.meta.max_depth_m,
            ):
                raise StoreError(f"{self.path}: created meanwhile by another process with another geometry") from None
            self.group = other.group
        else:
            self.group = zarr.open_group(str(final), mode="r+")
            self._created = True
        self._materialized = True

    def discard_if_unused(self) -> bool:
        """Remove the store again if this object created it and nothing is in it; whether it did.

        For a run that rolls back every shard it committed. The root is first renamed
        away, then checked again, and put back if any writer has started in it meanwhile,
        so a store another process writes into is never deleted.
        """
        if not self._created or not self.is_local:
            return False
        root = _local_path(self.path)
        if not _unused(root):
            return False
        trash = root.parent / f".{root.name}.removing.{os.getpid()}.{uuid.uuid4().hex[:12]}"
        try:
            os.rename(root, trash)
        except OSError:
            return False
        if not _unused(trash):
            os.rename(trash, root)
            return False
        shutil.rmtree(trash, ignore_errors=True)
        self._created = False
        return True

    @property
    def is_local(self) -> bool:
        return _is_local(self.path)

    # -- shards -------------------------------------------------------------------------
    def _shards_group(self, root: str = fmt.SHARDS) -> zarr.Group | None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # foreign folders are not shards
            try:
                grp = zarr.open_group(self.group.store, path=root, mode="r")
            except (FileNotFoundError, zarr.errors.GroupNotFoundError):
                return None
            except (ValueError, TypeError) as exc:
                raise StoreError(f"{self.path}/{root}/zarr.json: not valid zarr metadata ({exc})") from None
        return grp

    def shard_ids(self, root: str = fmt.SHARDS) -> list[str]:
        """Committed shards (of `root`: shards or episodes), sorted; never those under construction."""
        grp = self._shards_group(root)
        if grp is None:
            return []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ids = []
            for name in child_names(grp):
                member = open_member(grp, name, f"{self.path}/{root}")
                if isinstance(member, zarr.Group) and _depthkit_attrs(member).get("complete") is True:
                    ids.append(name)
        return sorted(ids)

    def shard(self, shard_id: str, root: str = fmt.SHARDS) -> Shard:
        grp = self._shards_group(root)
        member = None if grp is None or not shard_id else open_member(grp, shard_id, f"{self.path}/{root}")
        if member is None:
            raise StoreError(f"{self.path}: no {root[:-1]} {shard_id!r}")
        if not isinstance(member, zarr.Group) or _depthkit_attrs(member).get("complete") is not True:
            raise StoreError(f"{self.path}: no committed {root[:-1]} {shard_id!r}")
        return Shard(self, shard_id, member, root)

    def shards(self, kind: str | None = None) -> Iterator[Shard]:
        for sid in self.shard_ids():
            shard = self.shard(sid)
            if kind is None or shard.kind == kind:
                yield shard

    def find_source(self, sha256: str, **extra: Any) -> list[str]:
        """Ids of shards ingested from the source with this hash (and matching `extra` facts)."""
        found = []
        for shard in self.shards():
            if shard.sha256 != sha256:
                continue
            if all(shard.extra.get(k) == v for k, v in extra.items()):
                found.append(shard.id)
        return found

    def require_writable(self) -> None:
        if self.mode != "a":
            raise StoreError(f"{self.path}: store is open read-only")

    def remove_shard(self, shard_id: str, root: str = fmt.SHARDS) -> None:
        """Remove a committed shard: it disappears at once (moved aside, then deleted)."""
        self.require_writable()
        self.shard(shard_id, root)  # raises if absent
        if self.is_local:
            base = self.local_path
            trash = base / fmt.STAGING / f"{shard_id}.removed.{os.getpid()}.{os.urandom(4).hex()}"
            trash.parent.mkdir(parents=True, exist_ok=True)
            os.rename(base / root / shard_id, trash)
            shutil.rmtree(trash, ignore_errors=True)
        else:  # unlisted first, then deleted; a killed removal is left for 'depthkit gc'
            remove_group(self.group.store, f"{root}/{shard_id}")

    def unfinished(self) -> list[Unfinished]:
        """Shards a writer claimed and did not commit, and rewrite leases (object stores): never read.

        Killed writers leave them where there is no atomic rename; `depthkit gc` removes
        them (and finishes ready rewrites) once older than an age.
        """
        return unfinished(self)

    def stale_staging(self) -> list[str]:
        """Shards left under construction by killed writers (invisible to readers), parked ones excluded."""
        return stale_staging(self.local_path) if self.is_local else []

    def parked(self) -> list[Parked]:
        """Shards parked by `--replace` (missing ones are reinstated by the next writable open)."""
        return parked_shards(self.local_path) if self.is_local else []


def _unused(root: Path) -> bool:
    """Whether the store folder `root` holds nothing but what `create_store` wrote."""
    try:
        names = {p.name for p in root.iterdir()}
        shards = [p.name for p in (root / fmt.SHARDS).iterdir()] if (root / fmt.SHARDS).is_dir() else []
        staging = any((root / fmt.STAGING).iterdir()) if (root / fmt.STAGING).is_dir() else False
    except OSError:
        return False
    return names <= {"zarr.json", fmt.SHARDS, fmt.STAGING} and shards in ([], ["zarr.json"]) and not staging


def _read_meta(path: str, group: zarr.Group) -> StoreMeta:
    return meta_from_attrs(path, group.attrs.get(fmt.ATTRS_KEY))


def open_store(
    path: str | os.PathLike[str] | Location, mode: Mode = "r", storage_options: dict[str, Any] | None = None
) -> Store:
    """Open an existing store, a folder or an object-store URL; mode "r" never modifies it."""
    location = parse_location(path, storage_options)
    spath = str(path) if location.is_local and not isinstance(path, Location) else location.url
    if location.is_local:
        require_local_root(spath)
    target: Any = spath if location.is_local else zarr_store(location, read_only=mode == "r")
    try:
        group = zarr.open_group(target, mode="r" if mode == "r" else "r+")
    except (FileNotFoundError, zarr.errors.GroupNotFoundError):
        raise StoreNotFoundError(f"{spath}: no such store") from None
    except (ValueError, KeyError) as exc:
        raise StoreError(f"{spath}: not a readable zarr v3 group ({exc})") from None
    meta = _read_meta(spath, group)
    if mode == "a" and location.is_local:
        with contextlib.suppress(OSError):  # best effort: `check --repair` reports what it cannot do
            recover_parked(_local_path(spath))
    return Store(spath, group, meta, mode, location=location)


_MAX_SIDE = 8192  # pixels: what schemas/store.schema.json allows a store's height and width


def create_store(
    path: str | os.PathLike[str] | Location,
    *,
    height: int = fmt.DEFAULT_HEIGHT,
    width: int = fmt.DEFAULT_WIDTH,
    depth_unit_m: float = fmt.DEFAULT_DEPTH_UNIT_M,
    max_depth_m: float = fmt.DEFAULT_MAX_DEPTH_M,
    exist_ok: bool = False,
    storage_options: dict[str, Any] | None = None,
) -> Store:
    """Create a new store, or open an existing one when `exist_ok` (its geometry wins)."""
    location = parse_location(path, storage_options)
    spath = str(path) if location.is_local and not isinstance(path, Location) else location.url
    if not (1 <= height <= _MAX_SIDE and 1 <= width <= _MAX_SIDE):
        raise StoreError(f"{spath}: height and width must be 1 to {_MAX_SIDE} pixels, got {height}x{width}")
    if not (0 < depth_unit_m < math.inf and 0 < max_depth_m < math.inf):  # NaN fails both
        raise StoreError(
            f"{spath}: depth unit and max depth must be positive finite metres, got {depth_unit_m} and {max_depth_m}"
        )
    if not 1 <= max_depth_m / depth_unit_m <= np.iinfo(np.uint16).max:
        raise StoreError(f"{spath}: max depth {max_depth_m} m does not fit uint16 at {depth_unit_m} m units")
    if _is_local(spath) and (_local_path(spath) / "zarr.json").is_file():
        if exist_ok:
            return open_store(spath, "a", storage_options)
        raise StoreError(f"{spath}: a store already exists there")
    if _is_local(spath) and _local_path(spath).exists() and not _local_path(spath).is_dir():
        raise StoreError(f"{spath}: exists and is not a folder")
    if _is_local(spath) and _local_path(spath).exists() and any(_local_path(spath).iterdir()):
        raise StoreError(f"{spath}: exists and is not empty; choose a new path")
    meta = StoreMeta(height, width, depth_unit_m, max_depth_m)
    attrs = meta.to_attrs() | {"created": utc_now(), "depthkit_version": __version__}
    if not location.is_local:
        return _create_remote(location, attrs, meta, exist_ok)
    return _create_local(spath, attrs, meta, exist_ok)


def _create_remote(location: Location, attrs: dict[str, Any], meta: StoreMeta, exist_ok: bool) -> Store:
    """Create the store's root ``zarr.json`` by a conditional create: of two creators one makes it.

    The other opens it (`exist_ok`) or gets a `StoreError`, as for local stores. The root's
    attributes are complete in that one object, so a store is never seen half made.
    """
    zs = zarr_store(location)
    if not create_group(zs, "", attrs):
        if exist_ok:
            return open_store(location, "a")
        raise StoreError(f"{location.url}: a store already exists there")
    ensure_group(zs, fmt.SHARDS)
    return Store(location.url, zarr.open_group(zs, mode="r+"), meta, "a", location=location)


def _create_local(spath: str, attrs: dict[str, Any], meta: StoreMeta, exist_ok: bool) -> Store:
    """Build the store's root under a temporary name beside it, then rename it into place.

    The rename succeeds only onto nothing or an empty folder, so of two processes creating
    one store, exactly one creates it and the other finds it (and opens it when `exist_ok`);
    a store is never seen half made, and nothing but the temporary folder is removed. With
    `exist_ok` (what ingest uses) the rename waits for the first committed shard, so a run
    that fails before committing anything leaves no store and need delete none.
    """
    root = _local_path(spath)
    try:
        root.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"{spath}: cannot create its folder ({exc.strerror})") from None
    tmp = root.parent / f".{root.name}.creating.{os.getpid()}.{uuid.uuid4().hex[:12]}"
    try:
        group = zarr.open_group(str(tmp), mode="w-", attributes={fmt.ATTRS_KEY: attrs})
        group.create_group(fmt.SHARDS)
        if exist_ok:
            return Store(spath, group, meta, "a", pending=tmp)
        os.rename(tmp, root)
        created = Store(spath, zarr.open_group(spath, mode="r+"), meta, "a")
        created._created = True
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if (root / "zarr.json").is_file():  # another process created it first
            if exist_ok:
                return open_store(spath, "a")
            raise StoreError(f"{spath}: a store already exists there") from None
        raise StoreError(f"{spath}: cannot create the store ({exc.strerror or exc})") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return created


def writable_store(path: str, meta: StoreMeta | None = None, storage_options: dict[str, Any] | None = None) -> Store:
    """The store at `path` opened for writing, else a new one (geometry `meta`, default without).

    What each parallel task calls where it runs: the client checked everything and opened
    or created the store first; a fresh local store still appears only with its first
    commit, and of several tasks creating it one does and the others use it.
    """
    try:
        store = open_store(path, "a", storage_options)
    except StoreNotFoundError:
        geometry: dict[str, Any] = (
            {}
            if meta is None
            else {
                "height": meta.height,
                "width": meta.width,
                "depth_unit_m": meta.depth_unit_m,
                "max_depth_m": meta.max_depth_m,
            }
        )
        store = create_store(path, exist_ok=True, storage_options=storage_options, **geometry)
    store.require_writable()
    return store
