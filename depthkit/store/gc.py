"""``depthkit gc``: remove what killed writers left, once it is older than an age.

A killed writer leaves something readers never list: on a local store a folder in
``.staging/``; on an object store a claimed but uncommitted shard (``complete`` not true)
or a rewrite lease. Its age is judged by the start time the writer recorded (on a local
store by the newest modification time in the folder), so a writer still at work is left
alone as long as it has been writing for less than `older_than`. A rewrite lease that was
ready (every new array written) is applied rather than removed: the rewrite is finished.
Shards parked by a killed ``--replace`` are not garbage: opening the store to collect
reinstates them first (`depthkit.store.parking`).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any, Final

from depthkit.errors import InputError, ShardExistsError, StoreError
from depthkit.store import format as fmt
from depthkit.store.commit import LEASE_SUFFIX, Unfinished, apply_lease, delete_under
from depthkit.store.location import Location
from depthkit.store.store import Store, open_store

__all__ = ["GcReport", "collect_garbage", "gc_store", "parse_age"]

_UNITS: Final = {"s": 1, "m": 60, "h": 3600, "d": 86400, "w": 604800}
_AGE: Final = re.compile(r"(\d+(?:\.\d+)?)([smhdw])")


def parse_age(text: str) -> timedelta:
    """``"1h"``, ``"90m"``, ``"1h30m"``, ``"0s"``, ``"2d"`` -> a timedelta (a bare number is seconds)."""
    t = text.strip().lower()
    if re.fullmatch(r"\d+(?:\.\d+)?", t):
        return timedelta(seconds=float(t))
    if not t or _AGE.sub("", t):
        raise InputError(f"--older-than {text!r}: expected an age such as 30s, 15m, 1h, 2d or 1h30m")
    return timedelta(seconds=sum(float(n) * _UNITS[u] for n, u in _AGE.findall(t)))


@dataclass
class GcReport:
    """What `collect_garbage` did: paths relative to the store."""

    store: str
    older_than: timedelta
    dry_run: bool = False
    removed: list[str] = field(default_factory=list)
    finished: list[str] = field(default_factory=list)  # ready rewrites applied to their shards
    kept: list[str] = field(default_factory=list)  # unfinished but younger than `older_than`

    def to_dict(self) -> dict[str, Any]:
        return {
            "store": self.store,
            "older_than_s": self.older_than.total_seconds(),
            "dry_run": self.dry_run,
            "removed": self.removed,
            "finished": self.finished,
            "kept": self.kept,
        }


def _folder_age(path: Path, now: float) -> float:
    """Seconds since anything under `path` last changed (a writer at work keeps touching it)."""
    newest = path.lstat().st_mtime
    for sub in path.rglob("*"):
        try:
            newest = max(newest, sub.lstat().st_mtime)
        except FileNotFoundError:
            continue
    return now - newest


def _collect_local(store: Store, limit: float, report: GcReport) -> None:
    staging = store.local_path / fmt.STAGING
    now = datetime.now(UTC).timestamp()
    for name in store.stale_staging():
        path = staging / name
        try:
            old = _folder_age(path, now) >= limit
        except FileNotFoundError:
            continue  # its writer published or removed it meanwhile
        (report.removed if old else report.kept).append(f"{fmt.STAGING}/{name}")
        if old and not report.dry_run:
            shutil.rmtree(path, ignore_errors=True)


def _old(u: Unfinished, limit: float) -> bool:
    age = u.age_s()
    return age is None or age >= limit  # no start time recorded: not a live writer of this format


def _collect_unfinished(store: Store, limit: float, report: GcReport) -> None:
    found = store.unfinished()
    zs = store.group.store
    for u in (u for u in found if u.path.endswith(LEASE_SUFFIX)):  # leases first: applying one finishes a shard
        if not _old(u, limit):
            report.kept.append(u.path)
            continue
        if u.state == "ready":
            report.finished.append(u.path)
            if not report.dry_run:
                with contextlib.suppress(ShardExistsError):  # another writer took the name: the lease is gone
                    apply_lease(store, u.path)
            continue
        report.removed.append(u.path)
        if not report.dry_run:
            delete_under(zs, u.path)
    if report.finished and not report.dry_run:
        found = store.unfinished()
    for u in (u for u in found if not u.path.endswith(LEASE_SUFFIX)):
        if not _old(u, limit):
            report.kept.append(u.path)
            continue
        report.removed.append(u.path)
        if not report.dry_run:
            delete_under(zs, u.path)


def collect_garbage(store: Store, older_than: timedelta, *, dry_run: bool = False) -> GcReport:
    """Remove (or with `dry_run` only list) what killed writers left, older than `older_than`."""
    if not dry_run:
        store.require_writable()
    report = GcReport(store.path, older_than, dry_run)
    limit = older_than.total_seconds()
    if store.is_local:
        if not (store.local_path / "zarr.json").is_file():
            raise StoreError(f"{store.path}: no such store")
        _collect_local(store, limit, report)
    else:
        _collect_unfinished(store, limit, report)
    return report


def gc_store(
    path: str | os.PathLike[str] | Location,
    older_than: timedelta | str = "1h",
    *,
    dry_run: bool = False,
    storage_options: dict[str, Any] | None = None,
) -> GcReport:
    """Open the store at `path` and `collect_garbage` in it (what ``depthkit gc`` runs)."""
    age = parse_age(older_than) if isinstance(older_than, str) else older_than
    store = open_store(path, "r" if dry_run else "a", storage_options)
    return collect_garbage(store, age, dry_run=dry_run)
