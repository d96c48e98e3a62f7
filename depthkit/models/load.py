"""Models from checkpoints: the seVAE (or vanilla VAE), the CPN and the end-to-end CPN.

Each checkpoint holds a ``model_config`` that builds its model before the weights are
loaded: `SeVAEModelConfig` for a seVAE, `CPNConfig` (with ``end_to_end`` and
``input_size``) for a CPN. A seVAE checkpoint written before ``model_config`` existed is
read through its training ``config`` (its ``size`` and ``vanilla``), as then. One written
before ``grids`` was recorded is built with the grids its weights were trained with
(`depthkit.models.sevae.geometry_for`). Sizes beyond `MAX_MODEL_SIDE` are refused before
anything is allocated.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import torch

from depthkit.errors import InputError
from depthkit.models.checkpoint import (
    MAX_MODEL_SIDE,
    archive_tensor_bytes,
    checkpoint_bytes_bound,
    checkpoint_field,
    load_checkpoint,
    load_weights,
)
from depthkit.models.cpn import CPN, CPNConfig, EndToEndCPN
from depthkit.models.sevae import GRIDS, LATENT_DIM, SeVAE, SeVAEModelConfig, geometry_for

__all__ = ["checkpoint_kind", "load_cpn", "load_model", "make_cpn", "sevae_model_config"]


def checkpoint_kind(checkpoint: str | Path) -> str | None:
    """``"sevae"``, ``"cpn"`` or None (not a readable depthkit checkpoint), without building a model."""
    try:
        archive_tensor_bytes(checkpoint)  # declared sizes first: the meta load reads data.pkl
        found = torch.load(checkpoint, map_location="meta", weights_only=True).get("format")
    except Exception:
        return None
    for kind in ("sevae", "cpn"):
        if found == f"depthkit.{kind}-checkpoint":
            return kind
    return None


def sevae_model_config(state: dict[str, Any], checkpoint: str | Path) -> SeVAEModelConfig:
    """The `SeVAEModelConfig` of a loaded seVAE checkpoint; `InputError` if malformed."""
    saved = state.get("model_config")
    source = "model_config" if saved is not None else "config"
    raw = saved if saved is not None else checkpoint_field(state, "config", checkpoint)
    try:
        if not isinstance(raw, dict):
            raise TypeError("not a dict")
        size, vanilla, latent = raw.get("size"), raw.get("vanilla", False), raw.get("latent_dim", LATENT_DIM)
        grids = raw.get("grids") if saved is not None else None
        if not isinstance(size, str) or not isinstance(vanilla, bool) or not isinstance(latent, int):
            raise TypeError("size, vanilla or latent_dim of the wrong type")
        if grids is not None and grids not in GRIDS:
            raise TypeError(f"grids must be one of {', '.join(GRIDS)}")
        config = SeVAEModelConfig(size=size, vanilla=vanilla, latent_dim=latent)
        h, w = config.hw
    except (TypeError, InputError) as exc:
        raise InputError(f"{checkpoint}: checkpoint has a malformed {source!r} ({exc})") from None
    if max(h, w) > MAX_MODEL_SIDE:
        raise InputError(f"{checkpoint}: checkpoint's model size {h}x{w} exceeds {MAX_MODEL_SIDE} pixels a side")
    if not 0 < config.latent_dim <= MAX_MODEL_SIDE:
        raise InputError(f"{checkpoint}: checkpoint's latent width {config.latent_dim} is outside 1..{MAX_MODEL_SIDE}")
    return replace(config, grids=grids if isinstance(grids, str) else _grids_of_weights(state.get("model"), h, w))


def _grids_of_weights(weights: Any, height: int, width: int) -> str:
    """The grids of a checkpoint written before they were recorded: ``strided`` where its
    encoder's dense layer takes the strided network's features, else ``paper``. The two
    differ only in strides and in the dense layers' widths, so the weights tell them apart."""
    dense = weights.get("encoder.dense0.weight") if isinstance(weights, dict) else None
    if not isinstance(dense, torch.Tensor) or dense.ndim != 2:
        return "paper"
    try:
        strided = geometry_for(height, width, "strided").flat
    except InputError:
        return "paper"
    return "strided" if dense.shape[1] == strided else "paper"


def load_model(checkpoint: str | Path, map_location: str | torch.device = "cpu") -> tuple[SeVAE, SeVAEModelConfig]:
    """The seVAE of a checkpoint (in eval mode, on `map_location`) and its model config."""
    state = load_checkpoint(
        checkpoint, map_location, max_tensor_bytes=lambda s: _bound(lambda: sevae_model_config(s, checkpoint).build())
    )
    config = sevae_model_config(state, checkpoint)
    model = config.build()
    load_weights(model, state.get("model"), checkpoint)
    model.eval()
    return model.to(map_location), config


def _bound(build: Callable[[], torch.nn.Module]) -> int:
    """`checkpoint_bytes_bound` of the model `build` makes, built on the meta device (no memory)."""
    with torch.device("meta"):
        return checkpoint_bytes_bound(build())


def make_cpn(end_to_end: bool, size: tuple[int, int] | None, model_config: dict[str, Any]) -> torch.nn.Module:
    """A fresh CPN, or the end-to-end CPN at input `size`, from a `CPNConfig` dict."""
    if end_to_end:
        if size is None:
            raise ValueError("the end-to-end CPN needs an input size")
        return EndToEndCPN(size[0], size[1], CPNConfig(**model_config))
    return CPN(CPNConfig(**model_config))


def load_cpn(checkpoint: str | Path) -> tuple[torch.nn.Module, dict[str, Any]]:
    """The CPN (or end-to-end baseline) of a checkpoint, in eval mode, and its saved state."""
    state = load_checkpoint(checkpoint, kind="cpn", max_tensor_bytes=lambda s: _bound(lambda: _cpn_of(s, checkpoint)))
    model = _cpn_of(state, checkpoint)
    load_weights(model, state.get("model"), checkpoint)
    return model.eval(), state


def _cpn_of(state: dict[str, Any], checkpoint: str | Path) -> torch.nn.Module:
    """The untrained model a CPN checkpoint's config describes; `InputError` if malformed."""
    model_config = checkpoint_field(state, "model_config", checkpoint)
    size = state.get("input_size") or None
    sides = [*model_config.values(), *(size or ())]
    if (
        set(model_config) - {f.name for f in fields(CPNConfig)}
        or (size is not None and (not isinstance(size, list | tuple) or len(size) != 2))
        or not all(isinstance(v, int) and 0 < v <= MAX_MODEL_SIDE for v in sides)
        or (bool(state.get("end_to_end")) and size is None)
    ):
        raise InputError(f"{checkpoint}: checkpoint has a malformed 'model_config' or 'input_size'")
    try:
        return make_cpn(bool(state.get("end_to_end")), None if size is None else (size[0], size[1]), model_config)
    except ValueError as exc:
        raise InputError(f"{checkpoint}: checkpoint has a malformed 'model_config' ({exc})") from None
