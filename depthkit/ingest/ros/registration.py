"""Which frame stored colour is in, and the shard attributes that say so.

Colour is either registered into the depth frame (``--align-color``, the default where the
recording holds the colour camera_info and the depth-to-colour extrinsics), or fitted to the
store by its own size as before; either way the shard records ``color_intrinsics`` (the
intrinsics of the stored colour image, at store size) and, where known, the extrinsics. A
recording whose depth is ``aligned_depth_to_color`` is already in the colour camera's frame.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from depthkit.geometry import Intrinsics, fit_image, fit_intrinsics
from depthkit.ingest.errors import IngestError
from depthkit.ingest.ros.align import ColorAligner
from depthkit.ingest.ros.options import IngestOptions
from depthkit.ingest.ros.plan import Static, color_intrinsics_at, depth_intrinsics_at
from depthkit.ingest.ros.topics import Streams

__all__ = ["ALIGNED_DEPTH", "ColorRegistration"]

ALIGNED_DEPTH = "aligned_depth_to_color"


class ColorRegistration:
    """Per recording: whether to align, the aligner once sizes are known, and what to record."""

    def __init__(self, path: Path, streams: Streams, opts: IngestOptions, static: Static | None, hw: tuple[int, int]):
        self.path = path
        self.static = static
        self.opts = opts
        self.hw = hw
        self.has_color = streams.color is not None
        self.depth_in_color_frame = ALIGNED_DEPTH in streams.depth.topic
        extr = static.depth_to_color if static else None
        color_k = static.color_intrinsics if static else None
        can = self.has_color and extr is not None and color_k is not None
        if opts.align_color and self.has_color and not can and not self.depth_in_color_frame:
            missing = "the colour camera_info" if color_k is None else "depth-to-colour extrinsics"
            where = "RealSense .../tf/<ref> topics, or camera_info frame ids linked in /tf_static"
            raise IngestError(f"{path}: --align-color needs {missing} ({where}); the recording has none")
        self.align = bool(can and opts.align_color is not False and not self.depth_in_color_frame)
        self._aligner: ColorAligner | None = None
        self._depth_store_k: Intrinsics | None = None

    def prepare(self, rgb: np.ndarray) -> np.ndarray:
        """A decoded colour image as it waits for its depth frame: raw when aligning, else fitted."""
        if self.align:
            return np.ascontiguousarray(rgb)
        return np.ascontiguousarray(fit_image(rgb, self.hw, fit=self.opts.fit))

    def apply(
        self,
        depth_m: np.ndarray,
        color: np.ndarray | None,
        depth_size: tuple[int, int] | None,
        color_size: tuple[int, int] | None,
    ) -> np.ndarray | None:
        """The colour to store with `depth_m` (store size): aligned where asked, else as prepared."""
        if not self.align or color is None:
            return color
        if color_size is None or color.shape[:2] != color_size:  # black stand-in: no partner, or a bad frame
            return np.zeros((*self.hw, 3), np.uint8)
        if self._aligner is None:
            assert self.static is not None and self.static.depth_to_color is not None and depth_size is not None
            color_k = color_intrinsics_at(self.static, color_size)
            assert color_k is not None
            self._aligner = ColorAligner(self.depth_store_k(depth_size), self.hw, color_k, self.static.depth_to_color)
        return self._aligner(depth_m, color)

    def depth_store_k(self, depth_size: tuple[int, int]) -> Intrinsics:
        if self._depth_store_k is None:
            assert self.static is not None
            k = depth_intrinsics_at(self.static, self.opts.intrinsics, depth_size)
            if k is None:
                raise IngestError(f"{self.path}: no depth intrinsics to align colour with; give --intrinsics")
            self._depth_store_k = fit_intrinsics(k, depth_size, self.hw, self.opts.fit)
        return self._depth_store_k

    def attributes(self, depth_size: tuple[int, int] | None, color_size: tuple[int, int] | None) -> dict[str, Any]:
        """``color_intrinsics`` and ``extrinsics`` shard attributes, where known."""
        out: dict[str, Any] = {}
        if not self.has_color or self.static is None:
            return out
        if self.static.depth_to_color is not None:  # a fact of the recording, with or without stored colour
            out["extrinsics"] = {
                "depth_to_color": self.static.depth_to_color.to_dict(),
                "from": self.static.extrinsics_from,
            }
        if color_size is None:
            return out
        if self.align and depth_size is not None:
            out["color_intrinsics"] = self.depth_store_k(depth_size).to_dict()
        else:
            k = color_intrinsics_at(self.static, color_size)
            if k is not None:
                out["color_intrinsics"] = fit_intrinsics(k, color_size, self.hw, self.opts.fit).to_dict()
        return out

    def extra(self, color_stored: bool) -> dict[str, Any]:
        facts: dict[str, Any] = {"depth_frame": "color" if self.depth_in_color_frame else "depth"}
        if color_stored:
            facts["color_aligned"] = self.align or self.depth_in_color_frame
        return facts

    def notes(self, color_stored: bool) -> list[str]:
        """Lines for the ingest summary."""
        if self.depth_in_color_frame:
            return [f"depth is in the colour camera's frame: {ALIGNED_DEPTH}"]
        if self.align and color_stored:
            return ["colour aligned to depth"]
        return []
