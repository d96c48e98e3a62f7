"""Store format migrations: the only way the format's names may change.

A migration upgrades a store by exactly one version, in place, and bumps the root
``version`` attribute last. Each shard is rebuilt in ``.staging/`` and swapped in by the
same atomic publish that ingest uses, so a migration killed halfway leaves every shard
readable and is simply run again (shards already upgraded are skipped).

- 1 -> 2: a CRC32C on every chunk of every shard array (frames, timestamps, objects,
  latents), appended to the array's compressor chain; the pixels are unchanged.
- 2 -> 3: the digests that bind every array's files to their shard, array and block
  (`depthkit.store.digests`), computed from the shard indexes and chunk checksums and
  recorded in each shard's attributes; no data file changes (the staging copy links them).
  The digests record what the files hold now: damage from before is found by
  ``depthkit check --deep`` run first, not by the digests.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import zarr
from zarr.codecs import Crc32cCodec

from depthkit.errors import StoreError, StoreVersionError
from depthkit.store import format as fmt
from depthkit.store.blocks import checksummed, fast_layout, read_block, read_frames, write_block
from depthkit.store.commit import write_group_attrs
from depthkit.store.digests import shard_digests
from depthkit.store.location import parse_location, zarr_store
from depthkit.store.staging import discard, publish, stage_copy, staging_dir
from depthkit.store.store import Store, StoreMeta

__all__ = ["MIGRATIONS", "migrate", "store_version"]


Options = dict[str, Any] | None  # storage options of a store at an object-store URL


def _root(path: str | os.PathLike[str], storage_options: Options, mode: str = "r") -> zarr.Group:
    """The root group of the store at `path`, a folder or an object-store URL."""
    location = parse_location(path, storage_options)
    target: Any = str(path) if location.is_local else zarr_store(location, read_only=mode == "r")
    return zarr.open_group(target, mode=mode)  # type: ignore[arg-type]


def store_version(path: str | os.PathLike[str], storage_options: Options = None) -> int:
    try:
        group = _root(path, storage_options)
    except (FileNotFoundError, zarr.errors.GroupNotFoundError):
        raise StoreError(f"{path}: no such store") from None
    attrs = group.attrs.get(fmt.ATTRS_KEY)
    if not isinstance(attrs, dict) or attrs.get("format") != fmt.FORMAT:
        raise StoreError(f"{path}: not a depthkit store")
    return int(attrs.get("version", 0))


def _arrays(group: zarr.Group, prefix: str = "") -> list[str]:
    """Paths of every array in `group`, subgroups (``objects/``) included."""
    names = [prefix + name for name, _ in group.arrays()]
    for name, sub in group.groups():
        names += _arrays(sub, f"{prefix}{name}/")
    return names


def _add_crc(src: zarr.Array, group: zarr.Group, name: str, where: str) -> None:
    """Replace array `name` of `group` (a copy of `src`) by one whose chain ends in crc32c."""
    compressors = (*src.compressors, Crc32cCodec())
    dims = getattr(src.metadata, "dimension_names", None)
    attrs = dict(src.attrs)
    del group[name]
    new = group.create_array(
        name,
        shape=src.shape,
        chunks=src.chunks,
        shards=src.shards,
        dtype=src.dtype,
        filters=src.filters,
        serializer=src.serializer or "auto",
        compressors=compressors,
        fill_value=src.fill_value,
        dimension_names=dims,
        attributes=attrs,
    )
    if src.shards is not None and fast_layout(src) and fast_layout(new):
        for block in range(-(-src.shape[0] // src.shards[0])):
            write_block(new, block, read_block(src, block, where))
    elif src.size:
        new[...] = read_frames(src, 0, src.shape[0], where) if src.ndim else src[...]


def _checksum_shard(store: Store, root: str, shard_id: str) -> bool:
    """Rebuild one shard with checksums; False if it already had them."""
    src_path = store.local_path / root / shard_id
    src = zarr.open_group(str(src_path), mode="r")
    todo = [name for name in _arrays(src) if not checksummed(cast(zarr.Array, src[name]))]
    if not todo:
        return False
    staging = staging_dir(store, shard_id, "migrate")
    try:
        stage_copy(src_path, staging)
        copy = zarr.open_group(str(staging), mode="r+")
        for name in todo:
            parent, _, leaf = name.rpartition("/")
            group = cast(zarr.Group, copy[parent]) if parent else copy
            _add_crc(cast(zarr.Array, src[name]), group, leaf, f"{store.path}/{root}/{shard_id}/{name}")
        publish(store, staging, shard_id, replace=True, root=root)
    except BaseException:
        discard(staging)
        raise
    return True


def _store_at(path: str, version: int, storage_options: Options = None) -> Store:
    """The store at `path`, of format `version`, opened for migrating (`open_store` refuses it)."""
    group = _root(path, storage_options, "r+")
    attrs = cast(dict[str, Any], group.attrs[fmt.ATTRS_KEY])
    meta = StoreMeta(
        int(attrs["height"]), int(attrs["width"]), float(attrs["depth_unit_m"]), float(attrs["max_depth_m"]), version
    )
    location = parse_location(path, storage_options)
    return Store(path if location.is_local else location.url, group, meta, "a", location=location)


def _v1_to_v2(path: str, storage_options: Options = None) -> None:
    store = _store_at(path, 1, storage_options)
    if not store.is_local:  # format 1 was only ever written locally
        raise StoreError(f"{path}: migrating format 1 needs a local store")
    for root in (fmt.SHARDS, fmt.EPISODES):
        base = Path(store.local_path) / root
        for shard_id in store.shard_ids(root) if base.is_dir() else []:
            _checksum_shard(store, root, shard_id)


def _digest_shard(store: Store, root: str, shard_id: str) -> bool:
    """Record the digests of one shard; False if it has them.

    Locally through a staging copy of links, published; on an object store by rewriting the
    shard's ``zarr.json`` in place, one PUT that leaves it committed throughout.
    """
    src = zarr.open_group(store.group.store, path=f"{root}/{shard_id}", mode="r")
    attrs = dict(cast(dict[str, Any], src.attrs.get(fmt.ATTRS_KEY, {})))
    digests = shard_digests(src, root, shard_id)
    if attrs.get(fmt.DIGESTS) == digests:
        return False  # done by a migration killed later
    if not store.is_local:
        write_group_attrs(store.group.store, f"{root}/{shard_id}", attrs | {fmt.DIGESTS: digests})
        return True
    src_path = store.local_path / root / shard_id
    staging = staging_dir(store, shard_id, "migrate")
    try:
        stage_copy(src_path, staging)
        copy = zarr.open_group(str(staging), mode="r+")
        attrs[fmt.DIGESTS] = shard_digests(copy, root, shard_id)
        copy.attrs[fmt.ATTRS_KEY] = attrs
        publish(store, staging, shard_id, replace=True, root=root)
    except BaseException:
        discard(staging)
        raise
    return True


def _v2_to_v3(path: str, storage_options: Options = None) -> None:
    store = _store_at(path, 2, storage_options)
    for root in (fmt.SHARDS, fmt.EPISODES):
        for shard_id in store.shard_ids(root):
            _digest_shard(store, root, shard_id)


# version N -> function upgrading the store at a path from version N to N + 1
MIGRATIONS: dict[int, Callable[[str, Options], None]] = {1: _v1_to_v2, 2: _v2_to_v3}


def migrate(path: str | os.PathLike[str], storage_options: Options = None) -> list[int]:
    """Upgrade the store at `path` (a folder or, from format 2 on, an object-store URL) to the
    current format; returns the versions passed through."""
    version = store_version(path, storage_options)
    if version > fmt.VERSION:
        raise StoreVersionError(f"{path}: format version {version} is newer than this depthkit ({fmt.VERSION})")
    passed = []
    while version < fmt.VERSION:
        step = MIGRATIONS.get(version)
        if step is None:
            raise StoreVersionError(f"{path}: no migration from format version {version}")
        step(str(path), storage_options)
        group = _root(path, storage_options, "r+")
        attrs = dict(cast(dict[str, Any], group.attrs[fmt.ATTRS_KEY]))
        attrs["version"] = version + 1
        group.attrs[fmt.ATTRS_KEY] = attrs
        passed.append(version)
        version += 1
    return passed
