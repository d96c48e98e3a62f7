"""Checkpoints: plain containers of tensors, written atomically, read with ``weights_only=True``.

A checkpoint is a dict with ``format`` (``depthkit.<kind>-checkpoint``, e.g.
``depthkit.sevae-checkpoint``), ``version`` and what the trainer put in: for the seVAE
``epoch`` (epochs completed), ``config`` (the run's config as JSON-like values),
``model_config`` (what builds the model: `depthkit.models.load`), ``model`` and ``optimizer``
state dicts and ``metrics`` (one dict of floats per completed epoch).
Loading never unpickles arbitrary objects.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import torch

from depthkit.errors import InputError

__all__ = [
    "CHECKPOINT_VERSION",
    "MAX_MODEL_SIDE",
    "checkpoint_field",
    "checkpoint_format",
    "load_checkpoint",
    "load_weights",
    "save_checkpoint",
]

CHECKPOINT_VERSION = 1
# A checkpoint's config builds its model before the weights are checked: sizes beyond any
# depth camera's are refused first, so a crafted config cannot make torch allocate gigabytes.
MAX_MODEL_SIDE = 4096


def checkpoint_format(kind: str = "sevae") -> str:
    """The ``format`` entry of a checkpoint of `kind` (``sevae`` or ``cpn``)."""
    return f"depthkit.{kind}-checkpoint"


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
        raise InputError(f"{path}: not a readable checkpoint ({_reason(exc)})") from None
    if not isinstance(state, dict) or state.get("format") != checkpoint_format(kind):
        found = state.get("format") if isinstance(state, dict) else None
        raise InputError(f"{path}: not a depthkit {kind} checkpoint (format {found!r})")
    if int(state.get("version", 0)) > CHECKPOINT_VERSION:
        raise InputError(f"{path}: checkpoint version {state['version']} is newer than this depthkit reads")
    return state


_UNPICKLER = re.compile(r"WeightsUnpickler error: ([^\n]*?)(?: was not an allowed global| Please use|\n|$)")


def _reason(exc: Exception) -> str:
    """The gist of torch's (multi-line, advice-laden) load error, on one line."""
    text = str(exc)
    found = _UNPICKLER.search(text)
    if found:
        return f"holds objects other than tensors and plain values: {found.group(1).strip()}"
    first = text.strip().splitlines()[0] if text.strip() else type(exc).__name__
    return f"{type(exc).__name__}: {first.split('. ')[0].strip()}"


def checkpoint_field(state: dict[str, Any], key: str, path: str | Path, kind: type | tuple[type, ...] = dict) -> Any:
    """``state[key]``, checked to be of `kind`: a checkpoint missing it is named, not a KeyError."""
    value = state.get(key)
    if not isinstance(value, kind):
        what = "lacks" if value is None else "has a malformed"
        raise InputError(f"{path}: checkpoint {what} {key!r}")
    return value


def load_weights(model: torch.nn.Module, weights: Any, path: str | Path) -> None:
    """`model.load_state_dict(weights)`, with a mismatch told in one line (names the first key)."""
    if not isinstance(weights, dict) or not all(isinstance(v, torch.Tensor) for v in weights.values()):
        raise InputError(f"{path}: checkpoint's 'model' is not a dict of tensors")
    own = model.state_dict()
    missing = [k for k in own if k not in weights]
    unexpected = [k for k in weights if k not in own]
    wrong = [k for k in own if k in weights and tuple(weights[k].shape) != tuple(own[k].shape)]
    if wrong:
        k = wrong[0]
        raise InputError(
            f"{path}: weights do not fit the model its config describes ({len(wrong)} of another shape, "
            f"e.g. {k}: {list(weights[k].shape)} vs {list(own[k].shape)})"
        )
    if missing or unexpected:
        k = (missing or unexpected)[0]
        raise InputError(
            f"{path}: weights do not fit the model its config describes "
            f"({len(missing)} missing, {len(unexpected)} unexpected, e.g. {k!r})"
        )
    try:
        model.load_state_dict(weights)
    except RuntimeError as exc:  # dtypes that cannot be copied, ...
        raise InputError(f"{path}: weights do not fit the model ({_reason(exc)})") from None
