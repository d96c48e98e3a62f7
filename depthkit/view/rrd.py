"""What every `.rrd` writer shares: the lazy import of rerun-sdk, recordings saved to a file,
frame ranges, and the camera and image archetypes.

rerun-sdk is the optional extra ``depthkit[view]``; it is imported only here, on first use,
so the rest of depthkit works without it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from depthkit.errors import InputError
from depthkit.geometry import Intrinsics
from depthkit.outputs import output_target, replacing_file
from depthkit.ranges import parse_range
from depthkit.view.errors import ViewError

__all__ = [
    "APP_ID",
    "RDF",
    "camera",
    "image_format",
    "log_buffer",
    "open_recording",
    "parse_frames",
    "recording",
    "require_rerun",
    "rgb",
]

APP_ID = "depthkit"
RDF = "RDF"  # depthkit's optical axes: x right, y down, z forward


def require_rerun() -> ModuleType:
    """The ``rerun`` module, or a one-line error naming the extra to install."""
    try:
        import rerun
    except ImportError:
        raise ViewError("depthkit view needs rerun-sdk: pip install depthkit[view]") from None
    return rerun


def _check_out(path: Path) -> None:
    """A recording's file: ending in .rrd, in a folder that exists, a regular file or nothing yet."""
    if path.suffix != ".rrd":
        raise ViewError(f"{path}: a Rerun recording must end in .rrd")
    if not path.parent.is_dir():
        raise ViewError(f"{path}: folder {path.parent} does not exist")
    if path.is_dir():
        raise ViewError(f"{path}: is a folder")
    output_target(path)  # devices, fifos, sockets: refused


def open_recording(out: str | os.PathLike[str], name: str, *, recording_id: str | None = None) -> Any:
    """A recording stream of its own (never the global one) streaming into the file `out`."""
    rr = require_rerun()
    path = Path(out)
    _check_out(path)
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id or name)
    rec.send_recording_name(name)
    try:
        rec.save(str(path))
    except OSError as exc:  # pragma: no cover - permissions
        raise ViewError(f"{path}: cannot write ({exc.strerror})") from None
    return rec


@contextmanager
def recording(out: str | os.PathLike[str], name: str, *, recording_id: str | None = None) -> Iterator[Any]:
    """`open_recording` into a temporary file beside `out`, flushed, closed and moved over `out`
    at the end; on an error only the temporary file is removed (`depthkit.outputs`)."""
    require_rerun()
    _check_out(Path(out))
    with replacing_file(out) as tmp:
        rec = open_recording(tmp, name, recording_id=recording_id)
        try:
            yield rec
        finally:
            rec.flush()
            rec.disconnect()


def parse_frames(spec: str | None, n: int, what: str = "--frames") -> range:
    """``START:STOP`` (either may be left out; STOP beyond ``n`` is clipped to it) or ``I``, within ``n``.

    Negative or reversed ranges are errors (`depthkit.ranges`), not a view of nothing.
    """
    try:
        start, stop = parse_range(spec, what)
    except InputError as exc:
        raise ViewError(str(exc)) from None
    if spec is not None and ":" not in spec and spec.strip() and start >= n:
        raise ViewError(f"{what} {start} is out of range (0..{n - 1})")
    return range(n)[start:stop]


def camera(intrinsics: Intrinsics, width: int, height: int) -> Any:
    """The pinhole of a depthkit camera: images logged under it become a point cloud in 3-D.

    depthkit puts pixel centres at integer coordinates, Rerun at half-integers: the
    principal point moves by half a pixel.
    """
    rr = require_rerun()
    cx, cy = intrinsics.cx + 0.5, intrinsics.cy + 0.5
    k = np.array(
        [[intrinsics.fx, 0.0, cx], [0.0, intrinsics.fy, cy], [0.0, 0.0, 1.0]],
        dtype=np.float32,
    )
    return rr.Pinhole(image_from_camera=k, resolution=[width, height], camera_xyz=rr.ViewCoordinates.RDF)


def image_format(
    rec: Any, entity: str, archetype: str, height: int, width: int, model: str, dtype: str, **extra: Any
) -> None:
    """Log an image entity's format (and fixed fields such as ``meter``) once, statically.

    Frames then carry only their pixels (`log_buffer`): the viewer combines the two, and
    writing is about three times faster than a full archetype per frame.
    """
    rr = require_rerun()
    fmt = rr.components.ImageFormat(width, height, color_model=model, channel_datatype=dtype)
    rec.log(entity, getattr(rr, archetype).from_fields(format=fmt, **extra), static=True)


def log_buffer(rec: Any, entity: str, archetype: str, pixels: np.ndarray) -> None:
    """Log one frame's pixels at `entity`, whose format `image_format` gave."""
    rr = require_rerun()
    import pyarrow as pa

    flat = np.ascontiguousarray(pixels).reshape(-1).view(np.uint8)
    # an Arrow list of the pixels, handed over without a copy (rerun's own path copies twice)
    blob = pa.ListArray.from_arrays(
        pa.array([0, flat.size], pa.int32()), pa.array(flat), type=rr.components.ImageBufferBatch._ARROW_DATATYPE
    )
    rec.log(entity, getattr(rr, archetype).from_fields(buffer=blob))


def rgb(color: tuple[int, int, int] | np.ndarray) -> list[int]:
    return [int(c) for c in color]
