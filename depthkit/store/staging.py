"""The store's one way to change it: build in ``.staging/``, then `publish` in one rename.

Every writer (new shards, label rewrites, migrations, encodings, datapoint sets) builds
its result in a fresh folder from `staging_dir` and commits it with `publish`, so a killed
writer leaves only an invisible staging folder and a reader never sees half a shard.
`stage_copy` makes the copy of a committed shard that a rewrite starts from: unchanged
data files are hard-linked (copied where links are impossible), metadata files always
copied, so the copy is cheap and the old shard stays intact until the swap.

`rewrite_shard` is the way to replace some arrays of a committed shard on any store: on a
local one through a staging copy and `publish`, on an object store through the shard's
rewrite lease (`depthkit.store.commit`).
"""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zarr

from depthkit.errors import ShardExistsError, StagingLostError, StoreError
from depthkit.store import format as fmt
from depthkit.store.commit import apply_lease, delete_under, lease_path, mark_ready, take_lease
from depthkit.store.digests import with_digests
from depthkit.store.heartbeat import Heartbeat, start_heartbeat
from depthkit.store.parking import park_name
from depthkit.store.store import Store

__all__ = ["ShardRewrite", "discard", "heartbeat_of", "publish", "rewrite_shard", "stage_copy", "staging_dir"]

_heartbeats: dict[Path, Heartbeat] = {}  # staging folders of this process, until published or discarded


def staging_dir(store: Store, shard_id: str, purpose: str, *, create_store_dirs: bool = True) -> Path:
    """A fresh, empty folder under the store's ``.staging/`` for building `shard_id`.

    Its heartbeat (`depthkit.store.heartbeat`) is made first and renewed until `publish`
    or `discard`, so ``depthkit gc`` leaves the folder alone while this process builds in
    it. With `create_store_dirs` False the store folder must already exist: a store removed
    meanwhile must not come back half made, so that case raises a `StoreError`.
    """
    path = store.local_path / fmt.STAGING / f"{shard_id}.{purpose}.{uuid.uuid4().hex[:12]}"
    try:
        path.parent.mkdir(parents=create_store_dirs, exist_ok=True)
    except FileNotFoundError:
        raise StoreError(f"{store.path}: the store was removed while a writer opened it") from None
    heartbeat = start_heartbeat(store, f"{fmt.STAGING}/{path.name}", purpose)
    try:
        path.mkdir()
    except BaseException:
        heartbeat.release()
        raise
    _heartbeats[path] = heartbeat
    return path


def discard(staging: Path) -> None:
    """Remove a staging folder this process made, and its heartbeat."""
    shutil.rmtree(staging, ignore_errors=True)
    _release(staging)


def heartbeat_of(staging: Path) -> Heartbeat | None:
    """The heartbeat this process renews for its staging folder `staging` (None: not its own)."""
    return _heartbeats.get(staging)


def _release(staging: Path) -> None:
    heartbeat = _heartbeats.pop(staging, None)
    if heartbeat is not None:
        heartbeat.release()


def _verify(store: Store, staging: Path, shard_id: str) -> None:
    """Renew the staging's heartbeat one last time before its commit; fail if gc took it."""
    heartbeat = _heartbeats.get(staging)
    if heartbeat is None:
        return  # not made by `staging_dir` of this process
    try:
        heartbeat.verify(f"{store.path}: shard {shard_id!r}")
    except StagingLostError:
        discard(staging)
        raise


def stage_copy(src: Path, dst: Path, leave_out: set[str] | frozenset[str] = frozenset()) -> None:
    """Copy the shard folder `src` to `dst`, leaving out the top-level entries in `leave_out`."""
    for path in sorted(src.rglob("*")):
        rel = path.relative_to(src)
        if rel.parts[0] in leave_out:
            continue
        target = dst / rel
        if path.is_dir():
            target.mkdir(parents=True, exist_ok=True)
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        if path.name == "zarr.json":
            shutil.copy2(path, target)  # metadata may be rewritten: never share it
            continue
        try:
            os.link(path, target)
        except OSError:
            shutil.copy2(path, target)


def publish(store: Store, staging: Path, shard_id: str, *, replace: bool, root: str = fmt.SHARDS) -> None:
    """Move a complete staging folder to ``<root>/<shard_id>`` atomically.

    Replacing takes two renames: the old shard is parked in ``.staging/`` under a name
    holding this process's id, then the new one moved in. A writer killed between the two
    leaves the parked copy, which the next writable open (or ``depthkit check --repair``)
    moves back (see `depthkit.store.store.recover_parked`). A second writer that commits
    the same id first wins; this one gets a `ShardExistsError`.
    """
    _verify(store, staging, shard_id)
    store.materialize()  # a new store appears with its first shard
    (store.local_path / root).mkdir(exist_ok=True)
    if not (store.local_path / root / "zarr.json").exists():
        zarr.open_group(store.group.store, path=root, mode="a")
    target = store.local_path / root / shard_id
    old: Path | None = None
    if target.exists():
        if not replace:
            discard(staging)
            raise ShardExistsError(f"{store.path}: shard {shard_id!r} already exists (use --replace)")
        old = staging.parent / park_name(shard_id, root)
        os.rename(target, old)
    try:
        os.rename(staging, target)  # atomic; fails if another writer got there first, or gc took it
    except OSError:
        if old is not None:
            os.rename(old, target)
        taken = not staging.exists()
        discard(staging)
        if taken:
            lost = f"{store.path}: shard {shard_id!r}: its staging was removed before its commit"
            raise StagingLostError(lost) from None
        raise ShardExistsError(f"{store.path}: shard {shard_id!r} was committed by another writer") from None
    _release(staging)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@dataclass
class ShardRewrite:
    """A rewrite in progress: write the new arrays into `group`, set `attrs` to the new attributes."""

    group: zarr.Group
    attrs: dict[str, Any]


@contextmanager
def rewrite_shard(
    store: Store, shard_id: str, replaced: set[str], purpose: str, *, root: str = fmt.SHARDS
) -> Iterator[ShardRewrite]:
    """Replace the arrays (or groups) `replaced` of a committed shard; committed when the block ends.

    Readers see the old shard or the new one. Locally the new one is a staging copy
    published by rename; on an object store it is built in the shard's lease and applied
    (the shard is unlisted while its arrays are swapped). An error in the block discards
    the new arrays and leaves the shard as it was.
    """
    store.require_writable()
    if store.is_local:
        shard = store.shard(shard_id, root)
        staging = staging_dir(store, shard_id, purpose)
        try:
            stage_copy(store.local_path / root / shard_id, staging, replaced)
            rewrite = ShardRewrite(zarr.open_group(str(staging), mode="r+"), dict(shard.attrs))
            yield rewrite
            rewrite.attrs = with_digests(rewrite.attrs, rewrite.group, root, shard_id, replaced, whole=True)
            rewrite.group.attrs[fmt.ATTRS_KEY] = rewrite.attrs
        except BaseException:
            discard(staging)
            raise
        publish(store, staging, shard_id, replace=True, root=root)
        return
    zs = store.group.store
    heartbeat = start_heartbeat(store, lease_path(root, shard_id), purpose)  # before the lease: gc sees it live
    try:
        lease = take_lease(store, root, shard_id, purpose)  # first: while it is held no one swaps the shard
    except BaseException:
        heartbeat.release()
        raise
    try:
        shard = store.shard(shard_id, root)
        rewrite = ShardRewrite(zarr.open_group(zs, path=lease, mode="r+"), dict(shard.attrs))
        yield rewrite
        heartbeat.verify(f"{store.path}: {root}/{shard_id}")
        rewrite.attrs = with_digests(rewrite.attrs, rewrite.group, root, shard_id, replaced, whole=False)
        mark_ready(zs, lease, root, shard_id, rewrite.attrs, sorted(replaced))
    except BaseException:
        if not heartbeat.lost:  # a lease gc took is gc's to remove
            delete_under(zs, lease)
        heartbeat.release()
        raise
    try:
        apply_lease(store, lease)
    finally:
        heartbeat.release()
