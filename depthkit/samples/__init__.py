"""Sample data written from nothing: depth frames, ROS recordings and an NYU ``.mat`` file.

The demo, the benchmarks and the tests build their inputs here, in the exact formats the
readers in `depthkit.ingest` take; nothing in the library's reading path imports this
package. Names load on first use, so importing it (or the command line) pulls in neither
OpenCV nor rosbags nor h5py.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from depthkit.samples.frames import SyntheticFrame, synthetic_frames
    from depthkit.samples.nyu import write_demo_mat
    from depthkit.samples.ros import write_demo_recording, write_recording

__all__ = ["SyntheticFrame", "synthetic_frames", "write_demo_mat", "write_demo_recording", "write_recording"]

_HOME = {
    "SyntheticFrame": "frames",
    "synthetic_frames": "frames",
    "write_demo_mat": "nyu",
    "write_demo_recording": "ros",
    "write_recording": "ros",
}


def __getattr__(name: str) -> Any:
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
