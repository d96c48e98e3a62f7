"""Checkpoints: plain containers of tensors, written atomically, read with ``weights_only=True``.

A checkpoint is a dict with ``format`` (``depthkit.<kind>-checkpoint``, e.g.
``depthkit.sevae-checkpoint``), ``version`` and what the trainer put in: for the seVAE
``epoch`` (epochs completed), ``config`` (the run's config as JSON-like values), ``model``
and ``optimizer`` state dicts and ``metrics`` (one dict of floats per completed epoch).
Loading never unpickles arbitrary objects.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from depthkit.errors import InputError

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "checkpoint_format", "load_checkpoint", "save_checkpoint"]

CHECKPOINT_VERSION = 1


def checkpoint_format(kind: str = "sevae") -> str:
    return f"depthkit.{kind}-checkpoint"


CHECKPOINT_FORMAT = checkpoint_format("sevae")


def save_checkpoint(path: str | Path, state: dict[str, Any], *, kind: str = "sevae") -> Path:
    """Write `state` (plus format and version) to a temporary file, then rename over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        torch.save({**state, "format": checkpoint_format(kind), "version": CHECKPOINT_VERSION}, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def load_checkpoint(
    path: str | Path, map_location: str | torch.device = "cpu", *, kind: str = "sevae"
) -> dict[str, Any]:
    """The checkpoint's dict; `InputError` if it is missing, unreadable or of another kind."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such checkpoint")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise InputError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict) or state.get("format") != checkpoint_format(kind):
        found = state.get("format") if isinstance(state, dict) else None
        raise InputError(f"{path}: not a depthkit {kind} checkpoint (format {found!r})")
    if int(state.get("version", 0)) > CHECKPOINT_VERSION:
        raise InputError(f"{path}: checkpoint version {state['version']} is newer than this depthkit reads")
    return state
