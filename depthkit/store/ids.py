"""Shard ids and source hashes: the rules that make ingesting a source twice a no-op.

A shard's id is derived from its source's sha256, and every writer looks a source up by
that hash (`Store.find_source`) before writing, so these rules live with the store rather
than with any one ingester.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import Any

from depthkit.errors import InputError

__all__ = ["config_sha256", "file_sha256", "named_shard_id", "require_distinct_ids", "shard_id_for"]


def file_sha256(path: str | Path, chunk: int = 1 << 22) -> str:
    """sha256 of a file's bytes, or of every file under a folder (by relative path)."""
    p = Path(path)
    h = hashlib.sha256()
    files = [p] if p.is_file() else sorted(f for f in p.rglob("*") if f.is_file())
    for f in files:
        if p.is_dir():
            h.update(str(f.relative_to(p)).encode())
        with open(f, "rb") as fh:
            while block := fh.read(chunk):
                h.update(block)
    return h.hexdigest()


def config_sha256(config: dict[str, Any]) -> str:
    """sha256 of a generating config (canonical JSON): the source hash of generated data."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _clean(name: str, length: int) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "-", name).strip("-")[:length] or "source"


def shard_id_for(kind: str, name: str, sha256: str) -> str:
    """A readable, unique shard id: kind, a cleaned name, 10 hex digits of the source hash."""
    return f"{kind}-{_clean(name, 48)}-{sha256[:10]}"


def named_shard_id(kind: str, name: str, sha256: str) -> str:
    """`shard_id_for` for one of several units of one source (NYU scenes): 8 hex digits of
    the raw name's sha256 follow the cleaned name, so names that clean alike (``kitchen/1``
    and ``kitchen-1``, a shared 40-character prefix, two scripts the cleaning drops) differ."""
    tag = hashlib.sha256(name.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    return f"{kind}-{_clean(name, 40)}-{tag}-{sha256[:10]}"


def require_distinct_ids(units: list[tuple[str, str]], source: str) -> None:
    """Refuse a batch that would write one shard id twice, before anything is written.

    `units` are (unit name, shard id) pairs; the second writer of an id would replace (or
    skip) the first, so the run would count shards and frames that the store does not hold.
    """
    seen: dict[str, str] = {}
    for unit, sid in units:
        if sid in seen:
            raise InputError(f"{source}: {seen[sid]!r} and {unit!r} would both be written as shard {sid}")
        seen[sid] = unit
