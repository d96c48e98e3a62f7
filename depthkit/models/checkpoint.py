"""Checkpoints: plain containers of tensors, written atomically, read with ``weights_only=True``.

A checkpoint is a dict with ``format`` (``depthkit.<kind>-checkpoint``, e.g.
``depthkit.sevae-checkpoint``), ``version`` and what the trainer put in: for the seVAE
``epoch`` (epochs completed), ``config`` (the run's config as JSON-like values),
``model_config`` (what builds the model: `depthkit.models.load`), ``model`` and ``optimizer``
state dicts and ``metrics`` (one dict of floats per completed epoch).
Loading never unpickles arbitrary objects, and inflates nothing before the archive's declared
sizes are checked: ``data.pkl`` (the tree of plain values; tensors are separate members) at
most `MAX_PICKLE_BYTES`, the whole at most `MAX_CHECKPOINT_BYTES`, and, where the caller
knows the model the config describes (`depthkit.models.load`), the tensors at most what a
checkpoint of that model holds. Sizes are what the zip declares: torch allocates by them.
"""

from __future__ import annotations

import os
import re
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from depthkit.errors import InputError

__all__ = [
    "CHECKPOINT_VERSION",
    "MAX_CHECKPOINT_BYTES",
    "MAX_MODEL_SIDE",
    "MAX_PICKLE_BYTES",
    "archive_tensor_bytes",
    "checkpoint_bytes_bound",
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
# data.pkl holds configs, metrics and the tensors' names: kilobytes, a few MB after 10^5 epochs.
MAX_PICKLE_BYTES = 64 << 20
# The largest model trained here, the seVAE at 480x640 (24.4 M parameters), is 300 MB with
# Adam's two moments; a checkpoint eight times that is no checkpoint of these models.
MAX_CHECKPOINT_BYTES = 2400 << 20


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


def _size(n: int) -> str:
    return f"{n / (1 << 30):.1f} GiB" if n >= 1 << 30 else f"{n / (1 << 20):.1f} MiB"


def _declared(info: zipfile.ZipInfo) -> str:
    ratio = info.file_size / max(info.compress_size, 1)
    deflated = f", deflated {ratio:.0f}x" if ratio >= 10 else ""
    return f"{info.filename} inflates to {_size(info.file_size)}{deflated}"


def archive_tensor_bytes(path: str | Path) -> int:
    """Bytes the checkpoint's tensors inflate to, as its zip declares them; `InputError` for a
    file that is no zip (or a truncated one), has no ``data.pkl``, or declares more than any
    checkpoint holds. Nothing is inflated."""
    try:
        with zipfile.ZipFile(path) as archive:
            members = archive.infolist()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError) as exc:
        raise InputError(f"{path}: not a readable checkpoint (not a zip archive, or truncated: {exc})") from None
    pickles = [m for m in members if m.filename.endswith("/data.pkl") and m.filename.count("/") == 1]
    if len(pickles) != 1:
        raise InputError(f"{path}: not a readable checkpoint (a zip, but not one torch.save wrote: no data.pkl)")
    if pickles[0].file_size > MAX_PICKLE_BYTES:
        raise InputError(
            f"{path}: not a readable checkpoint ({_declared(pickles[0])}; a checkpoint's is under "
            f"{_size(MAX_PICKLE_BYTES)})"
        )
    total = sum(m.file_size for m in members)
    if total > MAX_CHECKPOINT_BYTES:
        biggest = max(members, key=lambda m: m.file_size)
        raise InputError(
            f"{path}: not a readable checkpoint (inflates to {_size(total)}, more than the "
            f"{_size(MAX_CHECKPOINT_BYTES)} of any model here; {_declared(biggest)})"
        )
    return total - pickles[0].file_size


def _torch_load(path: Path, map_location: str | torch.device) -> Any:
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise InputError(f"{path}: not a readable checkpoint ({_reason(exc)})") from None


def load_checkpoint(
    path: str | Path,
    map_location: str | torch.device = "cpu",
    *,
    kind: str = "sevae",
    max_tensor_bytes: Callable[[dict[str, Any]], int] | None = None,
) -> dict[str, Any]:
    """The checkpoint's dict; `InputError` if it is missing, unreadable or of another kind.

    The archive's declared sizes are checked first (`archive_tensor_bytes`), then its tree
    is read with every tensor on the meta device (nothing allocated) and checked;
    `max_tensor_bytes`, given that tree, says how many bytes of tensors the model its config
    describes can have, and a checkpoint with more is refused before its tensors are read.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such checkpoint")
    tensor_bytes = archive_tensor_bytes(path)
    skeleton = _torch_load(path, "meta")
    _check_kind(skeleton, path, kind)
    if max_tensor_bytes is not None:
        most = max_tensor_bytes(skeleton)
        if tensor_bytes > most:
            raise InputError(
                f"{path}: checkpoint's tensors inflate to {_size(tensor_bytes)}, more than the "
                f"{_size(most)} a checkpoint of the model its config describes holds"
            )
    state = _torch_load(path, map_location)
    _check_kind(state, path, kind)
    return state


def _check_kind(state: Any, path: Path, kind: str) -> None:
    if not isinstance(state, dict) or state.get("format") != checkpoint_format(kind):
        found = state.get("format") if isinstance(state, dict) else None
        raise InputError(f"{path}: not a depthkit {kind} checkpoint (format {found!r})")
    version = state.get("version", 0)
    if not isinstance(version, int) or version > CHECKPOINT_VERSION:
        raise InputError(f"{path}: checkpoint version {version!r} is newer than this depthkit reads")


def checkpoint_bytes_bound(model: torch.nn.Module) -> int:
    """Most tensor bytes a checkpoint of `model` holds: its weights, an optimizer's state of
    up to twice them (Adam's moments), once more to spare, and 1 MiB (step counts, rng states)."""
    weights = sum(t.numel() * t.element_size() for t in model.state_dict().values())
    return 4 * weights + (1 << 20)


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
