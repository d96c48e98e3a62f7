"""Committing shards on object storage, where there is no atomic rename.

A new shard is written under its final name. Its ``zarr.json`` is claimed first, by a
conditional create (`create_exclusive`: ``If-None-Match: *`` on S3), with attributes that
say who writes it since when and ``complete: false``; of two writers of one id only one
claims it, the other gets a `ShardExistsError` before it writes any data. The winner
writes the arrays, then the shard's attributes with ``complete: true``: readers list a
shard only from then on.

Rewriting a committed shard (``--replace``, ``label import``, ``encode``) takes the shard's
lease, the group ``.staging/<root>.<id>.rewrite``, by the same conditional create, builds
the new arrays there and marks the lease ready (the new attributes in it). Then it is
applied: the shard is marked incomplete, its replaced arrays deleted, the new ones copied
in, the new attributes written last, and the lease deleted. A lease that is ready is
applied again by `depthkit gc` if its writer was killed, so a killed rewrite never loses
the shard's other arrays. Everything unfinished records its start time, by which `gc`
judges its age.
"""

from __future__ import annotations

import json
import os
import socket
from collections.abc import AsyncIterator
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Final, Protocol, cast

import zarr
from zarr.abc.store import Store as ZarrStore
from zarr.core.buffer import cpu, default_buffer_prototype
from zarr.core.sync import sync

from depthkit.errors import ShardExistsError, StoreError
from depthkit.store import format as fmt
from depthkit.store.location import create_exclusive

__all__ = [
    "LEASE_SUFFIX",
    "Unfinished",
    "apply_lease",
    "claim_shard",
    "copy_under",
    "create_group",
    "delete_under",
    "ensure_group",
    "group_attrs",
    "lease_path",
    "mark_ready",
    "remove_group",
    "take_lease",
    "unfinished",
    "write_group_attrs",
    "writer_info",
]

LEASE_SUFFIX: Final = ".rewrite"
_ZARR_JSON: Final = "zarr.json"


class Store(Protocol):
    """What this module needs of a `depthkit.store.store.Store` (which imports this module)."""

    path: str
    group: zarr.Group

    @property
    def is_local(self) -> bool: ...


def writer_info(purpose: str) -> dict[str, Any]:
    """Who writes an unfinished group, and since when (`gc` judges its age by ``started``)."""
    return {
        "purpose": purpose,
        "started": datetime.now(UTC).isoformat(timespec="seconds"),
        "host": socket.gethostname(),
        "pid": os.getpid(),
    }


def _group_json(attrs: dict[str, Any]) -> bytes:
    doc = {"zarr_format": 3, "node_type": "group", "attributes": {fmt.ATTRS_KEY: attrs}}
    return json.dumps(doc, indent=2).encode()


def group_attrs(zs: ZarrStore, path: str) -> dict[str, Any] | None:
    """The depthkit attributes of the group at `path`, ``{}`` without any, None if no group is there."""
    buf = sync(zs.get(f"{path}/{_ZARR_JSON}", prototype=default_buffer_prototype()))
    if buf is None:
        return None
    try:
        doc = json.loads(buf.to_bytes())
    except ValueError:
        return {}
    attrs = doc.get("attributes", {}) if isinstance(doc, dict) else {}
    found = attrs.get(fmt.ATTRS_KEY, {}) if isinstance(attrs, dict) else {}
    return cast(dict[str, Any], found) if isinstance(found, dict) else {}


def write_group_attrs(zs: ZarrStore, path: str, attrs: dict[str, Any]) -> None:
    """Write the group ``zarr.json`` at `path` with depthkit attributes `attrs` (one PUT)."""
    sync(zs.set(f"{path}/{_ZARR_JSON}", cpu.Buffer.from_bytes(_group_json(attrs))))


def ensure_group(zs: ZarrStore, path: str) -> None:
    """Make the plain group `path` (``shards``, ``episodes``) if it is not there; racing makers agree."""
    create_exclusive(zs, f"{path}/{_ZARR_JSON}", json.dumps({"zarr_format": 3, "node_type": "group"}).encode())


def create_group(zs: ZarrStore, path: str, attrs: dict[str, Any]) -> bool:
    """Create the group `path` ("" for the root) with depthkit attributes `attrs` only if there is none."""
    return create_exclusive(zs, f"{path}/{_ZARR_JSON}" if path else _ZARR_JSON, _group_json(attrs))


def claim_shard(zs: ZarrStore, path: str, purpose: str, **extra: Any) -> bool:
    """Claim the group `path` for this writer; False when another writer holds it already."""
    return create_group(zs, path, {"complete": False, "writer": writer_info(purpose), **extra})


async def _collect(it: AsyncIterator[str]) -> list[str]:
    return [key async for key in it]


def keys_under(zs: ZarrStore, path: str) -> list[str]:
    """Every key under the group `path` (its own ``zarr.json`` included)."""
    prefix = path.rstrip("/") + "/"
    return sorted(k for k in sync(_collect(zs.list_prefix(prefix))) if k.startswith(prefix))


def _delete(zs: ZarrStore, keys: list[str]) -> None:
    if isinstance(zs, zarr.storage.ObjectStore) and keys:
        import obstore

        zs._check_writable()
        obstore.delete(zs.store, keys)  # S3: batched, up to 1000 keys a request
        return
    for key in keys:
        sync(zs.delete(key))


def delete_under(zs: ZarrStore, path: str, *, keep_root: bool = False) -> None:
    """Delete the group `path`; its own ``zarr.json`` last (or kept), so a killed delete stays listed as unfinished."""
    keys = keys_under(zs, path)
    top = f"{path}/{_ZARR_JSON}"
    _delete(zs, [k for k in keys if k != top])
    if not keep_root and top in keys:
        _delete(zs, [top])


def copy_under(zs: ZarrStore, src: str, dst: str) -> None:
    """Copy every object under `src` to the same place under `dst`, except `src`'s own ``zarr.json``.

    On an obstore-backed store the copy is the server's (no bytes through this machine).
    """
    top = f"{src}/{_ZARR_JSON}"
    keys = [k for k in keys_under(zs, src) if k != top]
    if isinstance(zs, zarr.storage.ObjectStore):
        import obstore

        for key in keys:
            obstore.copy(zs.store, key, dst + key[len(src) :], overwrite=True)
        return
    for key in keys:
        buf = sync(zs.get(key, prototype=default_buffer_prototype()))
        if buf is None:
            raise StoreError(f"{key}: vanished while it was copied")
        sync(zs.set(dst + key[len(src) :], buf))


def remove_group(zs: ZarrStore, path: str) -> None:
    """Remove a shard: first unlisted (marked incomplete), then its objects, its ``zarr.json`` last."""
    write_group_attrs(zs, path, {"complete": False, "writer": writer_info("remove")})
    delete_under(zs, path)


# -- leases: rewriting a committed shard ------------------------------------------------------
def lease_path(root: str, shard_id: str) -> str:
    """Where the one rewrite of shard `shard_id` of `root` at a time builds its arrays."""
    return f"{fmt.STAGING}/{root}.{shard_id}{LEASE_SUFFIX}"


def take_lease(store: Store, root: str, shard_id: str, purpose: str) -> str:
    """Take the lease of a shard for a rewrite; a `StoreError` if another writer holds it."""
    zs = store.group.store
    path = lease_path(root, shard_id)
    if not claim_shard(zs, path, purpose):
        since = _writer(group_attrs(zs, path) or {}).get("started", "an unknown time")
        raise StoreError(
            f"{store.path}: {root}/{shard_id} is being rewritten by another writer (since {since}); "
            "if none runs, 'depthkit gc' finishes or removes that rewrite"
        )
    return path


def mark_ready(
    zs: ZarrStore, lease: str, root: str, shard_id: str, shard: dict[str, Any], replaces: list[str] | None
) -> None:
    """Record that the lease holds the whole rewrite: from now on it is applied, by its writer or by `gc`.

    `replaces` names the arrays (or groups) of the shard the lease's take the place of;
    None replaces all of them.
    """
    held = group_attrs(zs, lease) or {}
    write_group_attrs(
        zs,
        lease,
        {
            "complete": False,
            "writer": held.get("writer", writer_info("rewrite")),
            "ready": True,
            "target": f"{root}/{shard_id}",
            "replaces": replaces,
            "shard": shard,
        },
    )


def apply_lease(store: Store, lease: str) -> str:
    """Put a ready lease's arrays and attributes into its shard, then delete the lease; the shard's path.

    Idempotent: applying a lease again after a kill gives the same shard.
    """
    zs = store.group.store
    meta = group_attrs(zs, lease)
    if not meta or meta.get("ready") is not True:
        raise StoreError(f"{store.path}: {lease} is not a finished rewrite")
    target = str(meta["target"])
    current = group_attrs(zs, target)
    marking = {"complete": False, "writer": meta.get("writer", writer_info("rewrite")), "rewriting": lease}
    if current is None:
        if not claim_shard(zs, target, "rewrite", rewriting=lease):
            delete_under(zs, lease)
            raise ShardExistsError(f"{store.path}: shard {target!r} was committed by another writer")
    elif current.get("complete") is False and current.get("rewriting") != lease:  # another writer's claim
        delete_under(zs, lease)
        raise ShardExistsError(
            f"{store.path}: {target} is being written by another writer "
            "(or was left unfinished by a killed one: 'depthkit gc' removes it)"
        )
    else:
        write_group_attrs(zs, target, marking)  # readers stop listing it while arrays are swapped
    replaces = meta.get("replaces")
    if replaces is None:
        delete_under(zs, target, keep_root=True)
    else:
        for name in replaces:
            delete_under(zs, f"{target}/{name}")
    copy_under(zs, lease, target)
    write_group_attrs(zs, target, dict(meta["shard"]))  # the commit marker comes last
    delete_under(zs, lease)
    return target


# -- what killed writers left -----------------------------------------------------------------
@dataclass(frozen=True)
class Unfinished:
    """A group a writer started and did not finish: an uncommitted shard or a rewrite lease."""

    path: str  # shards/<id>, episodes/<id>, datapoints/<name> or .staging/<root>.<id>.rewrite
    state: str  # writing, rewriting, removing (a shard); staging, ready (a lease)
    started: datetime | None  # None: no start time recorded (counts as old)
    writer: dict[str, Any]

    def age_s(self, now: datetime | None = None) -> float | None:
        if self.started is None:
            return None
        return ((now or datetime.now(UTC)) - self.started).total_seconds()

    def to_dict(self) -> dict[str, Any]:
        age = self.age_s()
        return {
            "path": self.path,
            "state": self.state,
            "started": self.started.isoformat() if self.started else None,
            "age_s": None if age is None else round(age),
            "host": self.writer.get("host"),
        }


def _writer(attrs: dict[str, Any]) -> dict[str, Any]:
    writer = attrs.get("writer")
    return cast(dict[str, Any], writer) if isinstance(writer, dict) else {}


def _started(writer: dict[str, Any]) -> datetime | None:
    if not isinstance(writer.get("started"), str):
        return None
    try:
        when = datetime.fromisoformat(writer["started"])
    except ValueError:
        return None
    return when if when.tzinfo else when.replace(tzinfo=UTC)


def _children(zs: ZarrStore, path: str) -> list[str]:
    async def names() -> list[str]:
        return [name async for name in zs.list_dir(path.rstrip("/") + "/")]

    return sorted(n.rstrip("/") for n in sync(names()) if n != _ZARR_JSON)


def unfinished(store: Store) -> list[Unfinished]:
    """Every uncommitted shard and rewrite lease in `store`, as listed now.

    Local stores commit by rename, so they hold none: what their killed writers leave is
    in ``.staging/`` (`Store.stale_staging`).
    """
    if store.is_local:
        return []
    zs = store.group.store
    out = []
    for root in (fmt.SHARDS, fmt.EPISODES, fmt.DATAPOINTS):
        for name in _children(zs, root):
            attrs = group_attrs(zs, f"{root}/{name}")
            if attrs is None or attrs.get("complete") is True:
                continue  # not a group (no zarr.json), or committed
            if root == fmt.DATAPOINTS and attrs.get("complete") is not False:
                continue  # sets written before they carried the marker are committed
            writer = _writer(attrs)
            state = (
                "rewriting" if "rewriting" in attrs else "removing" if writer.get("purpose") == "remove" else "writing"
            )
            out.append(Unfinished(f"{root}/{name}", state, _started(writer), writer))
    for name in _children(zs, fmt.STAGING):
        if not name.endswith(LEASE_SUFFIX):
            continue
        attrs = group_attrs(zs, f"{fmt.STAGING}/{name}")
        if attrs is None:
            continue
        writer = _writer(attrs)
        state = "ready" if attrs.get("ready") is True else "staging"
        out.append(Unfinished(f"{fmt.STAGING}/{name}", state, _started(writer), writer))
    return out
