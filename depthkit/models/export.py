"""Exporting the seVAE encoder (depth (B,1,H,W) -> mu (B,J)) to ONNX and TorchScript, and the CPN to ONNX.

The exported graph is run on random input and compared with PyTorch: with onnxruntime when
it is installed, otherwise with onnx's reference evaluator.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from depthkit.errors import InputError
from depthkit.models.load import checkpoint_kind, load_cpn, load_model
from depthkit.models.sevae import SeVAE
from depthkit.outputs import output_target

__all__ = [
    "CollisionProbabilities",
    "ExportReport",
    "MuEncoder",
    "export_cpn",
    "export_encoder",
    "export_model",
    "run_onnx",
]


class MuEncoder(nn.Module):
    """The encoder's mean only: what a robot runs."""

    def __init__(self, model: SeVAE) -> None:
        super().__init__()
        self.encoder = model.encoder

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.encoder(x)[0]


@dataclass(frozen=True)
class ExportReport:
    onnx: Path
    torchscript: Path | None
    max_abs_diff: float


def run_onnx(path: str | Path, x: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
    """The first output of the ONNX model at `path` for input `x` (the encoder's "depth", or a feed dict)."""
    feed = x if isinstance(x, dict) else {"depth": x}
    try:
        import onnxruntime as ort

        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        return np.asarray(sess.run(None, feed)[0])
    except ImportError:
        from onnx.reference import ReferenceEvaluator

        outputs: Any = ReferenceEvaluator(str(path)).run(None, feed)
        return np.asarray(outputs[0])


class CollisionProbabilities(nn.Module):
    """The CPN (or end-to-end baseline) ending in probabilities: what the planner runs."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, first: torch.Tensor, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.model(first, state, actions))


def export_cpn(checkpoint: str | Path, out: str | Path, *, atol: float = 1e-4, seed: int = 0) -> ExportReport:
    """Write the ONNX CPN (inputs latent or depth, state, actions; output probabilities) and check it."""
    model, state = load_cpn(checkpoint)
    net = CollisionProbabilities(model).eval()
    g = torch.Generator().manual_seed(seed)
    end_to_end = bool(state.get("end_to_end"))
    first_name = "depth" if end_to_end else "latent"
    if end_to_end:
        first = torch.rand(3, 1, *state["input_size"], generator=g)
    else:
        first = torch.randn(3, int(state["model_config"]["latent"]), generator=g)
    horizon = 15
    inputs = (first, torch.randn(3, 6, generator=g), torch.randn(3, horizon, 4, generator=g))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            net,
            inputs,
            str(out),
            input_names=[first_name, "state", "actions"],
            output_names=["collision"],
            dynamic_axes={
                first_name: {0: "batch"},
                "state": {0: "batch"},
                "actions": {0: "batch", 1: "horizon"},
                "collision": {0: "batch", 1: "horizon"},
            },
            opset_version=17,
            dynamo=False,
        )
    with torch.no_grad():
        ref = net(*inputs).numpy()
    got = run_onnx(out, {first_name: inputs[0].numpy(), "state": inputs[1].numpy(), "actions": inputs[2].numpy()})
    diff = float(np.abs(got - ref).max())
    if not np.isfinite(diff) or diff > atol:
        raise InputError(f"{out}: exported CPN differs from PyTorch by {diff:.3g} (> {atol})")
    return ExportReport(onnx=out, torchscript=None, max_abs_diff=diff)


def export_model(checkpoint: str | Path, out: str | Path, *, torchscript: bool = False) -> ExportReport:
    """Export whatever `checkpoint` holds: a seVAE's encoder, or a CPN."""
    output_target(out)  # a device, fifo or socket: refused before the checkpoint is read
    if torchscript:
        output_target(Path(out).with_suffix(".pt"))
    if checkpoint_kind(checkpoint) == "cpn":
        return export_cpn(checkpoint, out)
    return export_encoder(checkpoint, out, torchscript=torchscript)


def export_encoder(
    checkpoint: str | Path, out: str | Path, *, torchscript: bool = False, atol: float = 1e-4, seed: int = 0
) -> ExportReport:
    """Write the ONNX encoder (dynamic batch) and check it; `InputError` if it disagrees with PyTorch."""
    model, _ = load_model(checkpoint)
    enc = MuEncoder(model).eval()
    h, w = model.size
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(2, 1, h, w, generator=g)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript-based exporter needs no onnxscript
        torch.onnx.export(
            enc,
            (x,),
            str(out),
            input_names=["depth"],
            output_names=["mu"],
            dynamic_axes={"depth": {0: "batch"}, "mu": {0: "batch"}},
            opset_version=17,
            dynamo=False,
        )
    with torch.no_grad():
        ref = enc(x).numpy()
    got = run_onnx(out, x.numpy())
    diff = float(np.abs(got - ref).max())
    if not np.isfinite(diff) or diff > atol:
        raise InputError(f"{out}: exported encoder differs from PyTorch by {diff:.3g} (> {atol})")
    ts_path = None
    if torchscript:
        ts_path = out.with_suffix(".pt")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            traced = torch.jit.trace(enc, (x,))
            traced.save(str(ts_path))
    return ExportReport(onnx=out, torchscript=ts_path, max_abs_diff=diff)
