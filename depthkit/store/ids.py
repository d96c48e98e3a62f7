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

__all__ = ["config_sha256", "file_sha256", "shard_id_for"]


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


def shard_id_for(kind: str, name: str, sha256: str) -> str:
    """A readable, unique shard id: kind, a cleaned name, 10 hex digits of the source hash."""
    clean = re.sub(r"[^A-Za-z0-9_-]+", "-", name).strip("-")[:48] or "source"
    return f"{kind}-{clean}-{sha256[:10]}"
