"""Reconstructions in Rerun (`depthkit eval recon --rrd`): per evaluated image, the input
and every method's reconstruction side by side, on an ``image`` timeline.

Entities ``recon/<group>/input``, ``recon/<group>/<method>`` (depth images in metres:
normalised depth times the store's range) and ``recon/<group>/thin`` (the thin-obstacle
pixels the semantic rows of Table I are measured on); a default layout puts one view per
method in a row. Only the first `limit` images of each group are logged.
"""

from __future__ import annotations

import os
from collections import defaultdict
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from depthkit.view.rrd import open_recording, require_rerun

__all__ = ["ReconRecorder", "method_entity", "record_recon"]


def method_entity(name: str) -> str:
    """An entity-path name for a method ("seVAE (run)" -> "seVAE_run")."""
    out = "".join(c if c.isalnum() or c in "-_." else "_" for c in name).strip("_")
    while "__" in out:
        out = out.replace("__", "_")
    return out or "method"


class ReconRecorder:
    """`evaluate_recon`'s batch hook that writes the images into an `.rrd` file."""

    def __init__(self, out: str | os.PathLike[str], max_depth_m: float, *, limit: int = 64) -> None:
        self.rr = require_rerun()
        self.rec = open_recording(out, "reconstructions")
        self.max_depth_m = max_depth_m
        self.limit = limit
        self.count: dict[str, int] = defaultdict(int)
        self.methods: list[str] = []

    def __call__(
        self,
        x: torch.Tensor,
        valid: torch.Tensor,
        thin: torch.Tensor,
        recons: dict[str, torch.Tensor],
        groups: Sequence[str],
    ) -> None:
        rr, rec = self.rr, self.rec
        if not self.methods:
            self.methods = list(recons)
            self._layout(sorted(set(groups) | {"simulated", "real"}))
        for j, g in enumerate(groups):
            if self.count[g] >= self.limit:
                continue
            rec.set_time("image", sequence=self.count[g])
            base = f"recon/{g}"
            depth = (x[j, 0].numpy() * valid[j, 0].numpy()).astype(np.float32) * np.float32(self.max_depth_m)
            rec.log(f"{base}/input", rr.DepthImage(depth, meter=1.0, depth_range=(0.0, self.max_depth_m)))
            rec.log(f"{base}/thin", rr.SegmentationImage(thin[j, 0].numpy().astype(np.uint8)))
            for name, r in recons.items():
                d = np.clip(r[j, 0].float().numpy(), 0.0, 1.0).astype(np.float32) * np.float32(self.max_depth_m)
                rec.log(
                    f"{base}/{method_entity(name)}", rr.DepthImage(d, meter=1.0, depth_range=(0.0, self.max_depth_m))
                )
            self.count[g] += 1

    def _layout(self, groups: list[str]) -> None:
        """One row per group: input, then each method, side by side."""
        rrb: Any = self.rr.blueprint
        rows = []
        for g in groups:
            views = [rrb.Spatial2DView(origin=f"recon/{g}", contents=["$origin/input", "$origin/thin"], name="input")]
            views += [
                rrb.Spatial2DView(origin=f"recon/{g}/{method_entity(m)}", name=m, contents=["$origin"])
                for m in self.methods
            ]
            rows.append(rrb.Horizontal(*views, name=g))
        self.rec.send_blueprint(rrb.Blueprint(rrb.Vertical(*rows)))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


@contextmanager
def record_recon(
    store: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    limit: int = 64,
    storage_options: dict[str, Any] | None = None,
) -> Iterator[ReconRecorder]:
    """A `ReconRecorder` for `store`'s depth range, closed at the end; a failed run leaves no file."""
    from depthkit.store import open_store

    meta = open_store(store, storage_options=storage_options).meta
    recorder = ReconRecorder(out, meta.max_depth_m, limit=limit)
    try:
        yield recorder
    except BaseException:
        recorder.rec.disconnect()
        Path(out).unlink(missing_ok=True)
        raise
    recorder.close()
