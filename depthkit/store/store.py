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
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np
import zarr

from depthkit import __version__
from depthkit.errors import StoreError, StoreNotFoundError
from depthkit.store import format as fmt
from depthkit.store.commit import Unfinished, create_group, ensure_group, remove_group, unfinished
from depthkit.store.location import Location, parse_location, zarr_store
from depthkit.store.members import child_names, open_member
from depthkit.store.metadata import StoreMeta, is_local, local_path, meta_from_attrs, require_local_root
from depthkit.store.parking import Parked, park_name, parked_shards, recover_parked, stale_staging
from depthkit.store.shard import Shard, depthkit_attrs

__all__ = [
    "Parked",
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
        if not is_local(self.path):
            raise StoreError(f"{self.path}: operation needs a local store")
        if self._pending is not None and not self._materialized:
            return self._pending
        return local_path(self.path)

    def materialize(self) -> None:
        """Put a store made by ``create_store(exist_ok=True)`` in place under its name, atomically.

        A fresh root (its ``zarr.json`` files only) is renamed into place; writers already
        staging in the temporary folder keep their paths and publish into the real store.
        If another process created the store meanwhile, its store is used, provided its
        geometry is ours.
        """
        if self._pending is None or self._materialized:
            return
        final = local_path(self.path)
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
        root = local_path(self.path)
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
        return is_local(self.path)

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
                if isinstance(member, zarr.Group) and depthkit_attrs(member).get("complete") is True:
                    ids.append(name)
        return sorted(ids)

    def shard(self, shard_id: str, root: str = fmt.SHARDS) -> Shard:
        grp = self._shards_group(root)
        member = None if grp is None or not shard_id else open_member(grp, shard_id, f"{self.path}/{root}")
        if member is None:
            raise StoreError(f"{self.path}: no {root[:-1]} {shard_id!r}")
        if not isinstance(member, zarr.Group) or depthkit_attrs(member).get("complete") is not True:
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
            recover_parked(local_path(spath))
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
    if is_local(spath) and (local_path(spath) / "zarr.json").is_file():
        if exist_ok:
            return open_store(spath, "a", storage_options)
        raise StoreError(f"{spath}: a store already exists there")
    if is_local(spath) and local_path(spath).exists() and not local_path(spath).is_dir():
        raise StoreError(f"{spath}: exists and is not a folder")
    if is_local(spath) and local_path(spath).exists() and any(local_path(spath).iterdir()):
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
    root = local_path(spath)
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
