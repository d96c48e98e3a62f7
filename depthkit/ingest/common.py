"""What every ingester shares: source hashing, shard naming and the far-depth rule."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import Any, Literal

import numpy as np

from depthkit.errors import InputError

__all__ = ["FAR_MODES", "Far", "apply_far", "check_far", "config_sha256", "file_sha256", "shard_id_for"]

Far = Literal["clip", "invalid"]
FAR_MODES: tuple[Far, ...] = ("clip", "invalid")


def check_far(far: str) -> Far:
    """`far` if it is ``clip`` or ``invalid``; an `InputError` naming the option otherwise."""
    if far not in FAR_MODES:
        raise InputError(f"--far must be clip or invalid, got {far!r}")
    return far


def apply_far(depth_m: np.ndarray, max_depth_m: float, far: Far = "clip") -> np.ndarray:
    """Real depth readings beyond `max_depth_m`: clipped to it (``clip``) or left to be stored invalid.

    Beyond-range space is free space, and simulated frames see it as a valid `max_depth_m`;
    stored invalid, it reaches an encoder as 0, the nearest possible depth, which looks like an
    obstacle. The authors clip real depth to the maximum, hence the default. Only finite
    readings count: zeros, NaN and inf (no reading at all) stay invalid either way.
    """
    check_far(far)
    if far == "invalid":
        return depth_m
    with np.errstate(invalid="ignore"):
        beyond = np.isfinite(depth_m) & (depth_m > max_depth_m)
    if not beyond.any():
        return depth_m
    return np.where(beyond, np.asarray(max_depth_m, depth_m.dtype), depth_m)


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
    """sha256 of a generating config (canonical JSON)."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def shard_id_for(kind: str, name: str, sha256: str) -> str:
    """A readable, unique shard id: kind, a cleaned name, 10 hex digits of the source hash."""
    clean = re.sub(r"[^A-Za-z0-9_-]+", "-", name).strip("-")[:48] or "source"
    return f"{kind}-{clean}-{sha256[:10]}"
