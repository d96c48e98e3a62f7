"""``depthkit gc``: remove what killed writers left, once it is older than an age.

A killed writer leaves something readers never list: on a local store a folder in
``.staging/``; on an object store a claimed but uncommitted shard (``complete`` not true)
or a rewrite lease. A writer at work is known by its heartbeat (`depthkit.store.heartbeat`),
which it renews while it writes, so gc never removes what a live writer holds, however
long it has been writing. What no fresh heartbeat holds is removed once older than
`older_than`, judged by the start time the writer recorded (on a local store by the newest
modification time in the folder); its stale heartbeat is taken first, so a writer that was
only frozen fails at its commit instead of committing a partial shard. A rewrite lease that was
ready (every new array written) is applied rather than removed: the rewrite is finished.
Shards parked by a killed ``--replace`` are not garbage: opening the store to collect
reinstates them first (`depthkit.store.parking`).
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import shutil
import time
import uuid
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Any, Final

from depthkit.errors import InputError, ShardExistsError, StoreError
from depthkit.store import format as fmt
from depthkit.store.commit import LEASE_SUFFIX, Unfinished, apply_lease, delete_under, group_attrs, lease_path
from depthkit.store.heartbeat import delete_heartbeat, scan_heartbeats, take_heartbeat
from depthkit.store.location import Location
from depthkit.store.store import Store, open_store

__all__ = ["GcReport", "collect_garbage", "gc_store", "parse_age"]

_UNITS: Final = {"s": 1, "m": 60, "h": 3600, "d": 86400, "w": 604800}
_AGE: Final = re.compile(r"(\d+(?:\.\d+)?)([smhdw])")
MAX_AGE_DAYS: Final = 36500  # a century


def parse_age(text: str) -> timedelta:
    """``"1h"``, ``"90m"``, ``"1h30m"``, ``"0s"``, ``"2d"`` -> a timedelta (a bare number is seconds).

    Each unit at most once, and no more than `MAX_AGE_DAYS`: a longer age is a typo, and
    beyond about 2.7 million years no timedelta holds it.
    """
    t = text.strip().lower()
    shown = text if len(text) <= 24 else f"{text[:20]}..."
    if re.fullmatch(r"\d+(?:\.\d+)?", t):
        parts = [(t, "s")]
    elif not t or _AGE.sub("", t):
        raise InputError(f"--older-than {shown!r}: expected an age such as 30s, 15m, 1h, 2d or 1h30m")
    else:
        parts = _AGE.findall(t)
    units = [u for _, u in parts]
    if len(set(units)) != len(units):
        raise InputError(f"--older-than {shown!r}: each unit at most once, e.g. 1h30m")
    seconds = sum(float(n) * _UNITS[u] for n, u in parts)
    if not math.isfinite(seconds) or seconds > MAX_AGE_DAYS * 86400:
        raise InputError(f"--older-than {shown!r}: longer than {MAX_AGE_DAYS} days")
    return timedelta(seconds=seconds)


@dataclass
class GcReport:
    """What `collect_garbage` did: paths relative to the store."""

    store: str
    older_than: timedelta
    dry_run: bool = False
    removed: list[str] = field(default_factory=list)
    finished: list[str] = field(default_factory=list)  # ready rewrites applied to their shards
    kept: list[str] = field(default_factory=list)  # unfinished but younger than `older_than`
    live: list[str] = field(default_factory=list)  # held by a writer at work (a fresh heartbeat)

    def to_dict(self) -> dict[str, Any]:
        return {
            "store": self.store,
            "older_than_s": self.older_than.total_seconds(),
            "dry_run": self.dry_run,
            "removed": self.removed,
            "finished": self.finished,
            "kept": self.kept,
            "live": self.live,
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


class _Heartbeats:
    """The store's heartbeats as found at the start of a collection: who is still at work."""

    def __init__(self, store: Store) -> None:
        self.store = store
        self.used: set[str] = set()
        self.scan()

    def scan(self) -> None:
        """Read them; after listing what they may hold: a writer makes its heartbeat first."""
        now = time.time()
        self.beats = scan_heartbeats(self.store)
        self.live = {b.held for b in self.beats if b.fresh(now)}

    def take(self, held: str) -> bool:
        """Take every stale heartbeat of `held` from its writer; False if one was renewed or taken meanwhile."""
        for beat in (b for b in self.beats if b.held == held):
            self.used.add(beat.key)
            if not take_heartbeat(self.store, beat):
                return False
        return True

    def finish(self, report: GcReport, pending: set[str]) -> None:
        """Delete the heartbeats taken, and stale ones whose writer left nothing `pending` (unfinished)."""
        now = time.time()
        for beat in self.beats:
            if beat.key not in self.used:
                if beat.fresh(now) or beat.held in self.live or beat.held in pending:
                    continue
                report.removed.append(beat.key)  # its writer died before or after what it held
            if not report.dry_run:
                with contextlib.suppress(FileNotFoundError):
                    delete_heartbeat(self.store, beat.key)


def _collect_local(store: Store, limit: float, report: GcReport) -> None:
    staging = store.local_path / fmt.STAGING
    pending = store.stale_staging()
    beats = _Heartbeats(store)
    now = time.time()
    for name in pending:
        path = staging / name
        held = f"{fmt.STAGING}/{name}"
        if held in beats.live:
            report.live.append(held)
            continue
        try:
            old = _folder_age(path, now) >= limit
        except FileNotFoundError:
            continue  # its writer published or removed it meanwhile
        if not old:
            report.kept.append(held)
            continue
        if report.dry_run:
            report.removed.append(held)
            continue
        if not beats.take(held):  # first: its writer, should it wake, finds it gone and does not commit
            continue
        trash = staging / f"{name}.removed.{os.getpid()}.{uuid.uuid4().hex[:8]}"
        try:
            os.rename(path, trash)  # one step: either its writer published it or it is ours
        except FileNotFoundError:
            continue
        report.removed.append(held)
        shutil.rmtree(trash, ignore_errors=True)
    beats.finish(report, {f"{fmt.STAGING}/{name}" for name in pending})


def _old(u: Unfinished, limit: float) -> bool:
    age = u.age_s()
    return age is None or age >= limit  # no start time recorded: not a live writer of this format


def _judge(u: Unfinished, limit: float, beats: _Heartbeats, report: GcReport) -> bool:
    """Whether `u` is a dead writer's, old enough to collect (taking its heartbeat if so)."""
    if u.path in beats.live:
        report.live.append(u.path)
        return False
    if not _old(u, limit):
        report.kept.append(u.path)
        return False
    now = group_attrs(beats.store.group.store, u.path)
    if now is None or now.get("complete") is True:
        return False  # committed or removed by its writer since it was listed
    if not report.dry_run and not beats.take(u.path):
        report.live.append(u.path)  # its writer renewed its heartbeat just now
        return False
    return True


def _collect_unfinished(store: Store, limit: float, report: GcReport) -> None:
    found = store.unfinished()
    beats = _Heartbeats(store)
    zs = store.group.store
    for u in (u for u in found if u.path.endswith(LEASE_SUFFIX)):  # leases first: applying one finishes a shard
        if not _judge(u, limit, beats, report):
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
        beats.scan()
    leases = {u.path for u in found if u.path.endswith(LEASE_SUFFIX)}
    for u in (u for u in found if not u.path.endswith(LEASE_SUFFIX)):
        root, _, name = u.path.partition("/")
        if u.state == "rewriting" and lease_path(root, name) in leases:
            report.kept.append(u.path)  # its rewrite's lease finishes it: deleting it would lose its arrays
            continue
        if not _judge(u, limit, beats, report):
            continue
        report.removed.append(u.path)
        if not report.dry_run:
            delete_under(zs, u.path)
    beats.finish(report, {u.path for u in found})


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
