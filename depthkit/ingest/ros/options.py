"""What an ingest of ROS recordings is asked to do, and what it reports."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from depthkit.errors import InputError
from depthkit.geometry import Fit, Intrinsics
from depthkit.ingest.common import Far, check_far

__all__ = ["DEFAULT_DEPTH_UNITS_M", "BadFrames", "IngestOptions", "IngestResult", "parse_intrinsics"]

DEFAULT_DEPTH_UNITS_M = 0.001
BadFrames = Literal["skip", "fail"]


@dataclass(frozen=True)
class IngestOptions:
    depth_topic: str | None = None
    color_topic: str | None = None
    every: int = 1
    min_interval_s: float = 0.0
    max_frames: int | None = None
    depth_units_m: float | None = None  # overrides the recording's
    intrinsics: Intrinsics | None = None  # at the recording's resolution; overrides camera_info
    fit: Fit = "crop"
    replace: bool = False
    bad_frames: BadFrames = "skip"  # a corrupt depth message: skipped and counted, or fatal
    fail_fast: bool = False  # in a batch, stop at the first recording that fails
    recover: bool = False  # read what a truncated recording holds (no index, summary or metadata)
    align_color: bool | None = None  # register colour into the depth frame; None: where extrinsics exist
    far: Far = "clip"  # depth beyond the store's max_depth_m: clipped to it (valid) or invalid

    def check(self) -> None:
        if self.bad_frames not in ("skip", "fail"):
            raise InputError(f"--bad-frames must be skip or fail, got {self.bad_frames!r}")
        if self.every < 1:
            raise InputError(f"--every must be >= 1, got {self.every}")
        if self.min_interval_s < 0:
            raise InputError(f"--min-interval must be >= 0, got {self.min_interval_s}")
        if self.max_frames is not None and self.max_frames < 1:
            raise InputError(f"--max-frames must be >= 1, got {self.max_frames}")
        if self.depth_units_m is not None and not self.depth_units_m > 0:
            raise InputError(f"--depth-units must be > 0, got {self.depth_units_m}")
        if self.fit not in ("crop", "stretch"):
            raise InputError(f"--fit must be crop or stretch, got {self.fit!r}")
        check_far(self.far)


@dataclass(frozen=True)
class IngestResult:
    path: Path
    shard_id: str
    n_frames: int
    skipped: bool
    message: str
    color_frames: int = 0
    skipped_frames: int = 0  # bad frames left out (--bad-frames skip)
    error: str | None = None  # why the recording failed (in a batch, which goes on)

    @property
    def failed(self) -> bool:
        return self.error is not None


def parse_intrinsics(text: str) -> Intrinsics:
    """``"fx,fy,cx,cy"`` -> Intrinsics."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 4 or not values[0] > 0 or not values[1] > 0:
        raise InputError(f"--intrinsics must be fx,fy,cx,cy with fx, fy > 0, got {text!r}")
    return Intrinsics(*values)
