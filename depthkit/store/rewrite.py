"""Changing a committed shard: build a copy in ``.staging/``, then publish it in one rename.

Unchanged data files are hard-linked (copied where links are impossible), metadata files
always copied, so the copy is cheap and the old shard stays intact until the swap. Used by
label rewrites and by ``depthkit encode``.
"""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path

from depthkit.store import format as fmt
from depthkit.store.store import Store

__all__ = ["stage_copy", "staging_dir"]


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


def staging_dir(store: Store, shard_id: str, purpose: str) -> Path:
    """A fresh, unique folder under the store's ``.staging/`` for rebuilding `shard_id`."""
    path = store.local_path / fmt.STAGING / f"{shard_id}.{purpose}.{uuid.uuid4().hex[:12]}"
    path.parent.mkdir(parents=True, exist_ok=True)
    return path
