"""Shards parked by ``--replace`` between its two renames, and putting them back.

Replacing a committed shard parks the old folder in ``.staging/`` under a name that holds
the replacing process's id, then moves the new one in. A process killed between the two
leaves the shard missing; `recover_parked` (run by every writable open and by ``depthkit
check --repair``) moves the parked copy back when no new shard took its place and its
writer no longer runs, and deletes parked copies that were replaced.
"""

from __future__ import annotations

import os
import re
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path

from depthkit.store import format as fmt

__all__ = ["Parked", "park_name", "parked_shards", "process_alive", "recover_parked", "stale_staging"]

HEARTBEAT = ".alive"  # the suffix of writers' heartbeats (depthkit.store.heartbeat.SUFFIX)
_PARKED = re.compile(r"^(?P<id>.+)\.replaced\.(?P<root>shards|episodes|datapoints)\.(?P<pid>\d+)\.[0-9a-f]+$")


def park_name(shard_id: str, root: str) -> str:
    """Name under ``.staging/`` for a shard set aside while `--replace` swaps in its successor."""
    return f"{shard_id}.replaced.{root}.{os.getpid()}.{uuid.uuid4().hex[:12]}"


def process_alive(pid: int) -> bool:
    """Whether process `pid` of this host runs (a process of another user counts as running)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@dataclass(frozen=True)
class Parked:
    """A shard parked by a `--replace` (see `park_name`)."""

    name: str  # folder name under .staging/
    shard_id: str
    root: str
    pid: int
    writer_alive: bool  # the replacing process still runs: it is between its two renames
    replaced: bool  # a shard of that id is committed again: the parked copy is obsolete

    @property
    def missing(self) -> bool:
        """The replace was interrupted: the shard is gone until this copy is reinstated."""
        return not self.writer_alive and not self.replaced


def parked_shards(root: Path) -> list[Parked]:
    """Parked shards under the local store `root`."""
    staging = root / fmt.STAGING
    out = []
    for entry in sorted(staging.iterdir()) if staging.is_dir() else []:
        m = _PARKED.match(entry.name)
        if m is None:
            continue
        target = root / m["root"] / m["id"] / "zarr.json"
        pid = int(m["pid"])
        out.append(Parked(entry.name, m["id"], m["root"], pid, process_alive(pid), target.is_file()))
    return out


def stale_staging(root: Path) -> list[str]:
    """Names under ``.staging/`` of the local store `root` that writers are building or killed ones
    left; parked shards and heartbeats (`depthkit.store.heartbeat`) excluded."""
    staging = root / fmt.STAGING
    parked = {p.name for p in parked_shards(root)}
    if not staging.is_dir():
        return []
    return sorted(p.name for p in staging.iterdir() if p.name not in parked and not p.name.endswith(HEARTBEAT))


def recover_parked(root: Path) -> tuple[list[str], list[str]]:
    """Finish what killed replacements left: reinstate parked shards nothing took the place of,
    delete parked copies that were replaced. Returns (reinstated ids, deleted folder names)."""
    reinstated, deleted = [], []
    for p in parked_shards(root):
        if p.writer_alive:
            continue
        source = root / fmt.STAGING / p.name
        if p.missing:
            (root / p.root).mkdir(exist_ok=True)
            try:
                os.rename(source, root / p.root / p.shard_id)
            except OSError:  # another process reinstated it, or a new shard arrived meanwhile
                continue
            reinstated.append(p.shard_id)
        else:
            trash = root / fmt.STAGING / f"{p.shard_id}.removed.{os.getpid()}.{uuid.uuid4().hex[:8]}"
            try:
                os.rename(source, trash)
            except OSError:
                continue
            shutil.rmtree(trash, ignore_errors=True)
            deleted.append(p.name)
    return reinstated, deleted
