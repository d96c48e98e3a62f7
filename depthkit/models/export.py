"""Exporting the seVAE encoder (depth (B,1,H,W) -> mu (B,J)) to ONNX, and TorchScript.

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
from depthkit.models.sevae import SeVAE
from depthkit.train.sevae import load_model

__all__ = ["ExportReport", "MuEncoder", "export_encoder", "run_onnx"]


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


def run_onnx(path: str | Path, x: np.ndarray) -> np.ndarray:
    try:
        import onnxruntime as ort

        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        return np.asarray(sess.run(None, {"depth": x})[0])
    except ImportError:
        from onnx.reference import ReferenceEvaluator

        outputs: Any = ReferenceEvaluator(str(path)).run(None, {"depth": x})
        return np.asarray(outputs[0])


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
