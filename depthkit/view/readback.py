"""Reading a written `.rrd` back through Rerun's own dataframe API (``rerun.chunk`` and
DataFusion): what the tests and `bench/view.py` check a view against.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from depthkit.view.rrd import require_rerun

__all__ = ["RrdTable", "read_rrd"]

_DTYPES = {"U8": np.uint8, "U16": np.uint16, "F32": np.float32, "I32": np.int32, "F16": np.float16}
_CHANNELS = {"L": 1, "RGB": 3, "RGBA": 4}


class RrdTable:
    """One timeline's rows of a recording as an Arrow table, with image decoding."""

    def __init__(self, table: Any, index: str) -> None:
        self.table = table
        self.index = index

    @property
    def columns(self) -> list[str]:
        return list(self.table.column_names)

    def entities(self) -> set[str]:
        return {c.split(":", 1)[0] for c in self.columns if c.startswith("/")}

    def rows(self, entity: str, component: str) -> list[int]:
        """Index values of the rows where `entity` has `component` (e.g. ``DepthImage:buffer``)."""
        col = self.table.column(f"{entity}:{component}").to_pylist()
        idx = self.table.column(self.index).to_pylist()
        return [int(_as_int(i)) for i, v in zip(idx, col, strict=True) if v is not None]

    def image(self, entity: str, archetype: str, at: int) -> np.ndarray:
        """The image logged at `entity` (``DepthImage``, ``Image``, ``SegmentationImage``) at index `at`."""
        idx = [int(_as_int(i)) for i in self.table.column(self.index).to_pylist()]
        row = next(k for k, i in enumerate(idx) if i == at and self._has(entity, archetype, k))
        cell = self.table.column(f"{entity}:{archetype}:buffer")[row]
        raw = cell.values.flatten().to_numpy(zero_copy_only=False)  # one blob per row
        fmt = _first(self.table.column(f"{entity}:{archetype}:format")[row].as_py())
        data = np.ascontiguousarray(raw).view(_DTYPES[_name(fmt.get("channel_datatype"), "U8")])
        shape: tuple[int, ...] = (int(fmt["height"]), int(fmt["width"]))
        channels = _CHANNELS[_name(fmt.get("color_model"), "L")]
        return data.reshape(shape + ((channels,) if channels > 1 else ()))

    def _has(self, entity: str, archetype: str, row: int) -> bool:
        return self.table.column(f"{entity}:{archetype}:buffer")[row].as_py() is not None


def _first(v: Any) -> Any:
    return v[0] if isinstance(v, list) else v


def _as_int(v: Any) -> int:
    if hasattr(v, "value"):
        return int(v.value)
    if hasattr(v, "total_seconds") and not isinstance(v, int):
        return round(v.total_seconds() * 1e9)
    return int(v)


def _name(value: Any, default: str) -> str:
    """Rerun stores enums as numbers in Arrow; map them back to names."""
    if value is None:
        return default
    if isinstance(value, str):
        return value.upper()
    require_rerun()
    from rerun.encodings import ChannelDatatype, ColorModel

    enum: Any = ChannelDatatype if default == "U8" else ColorModel
    try:
        return str(enum(int(value)).name).upper()
    except ValueError:
        return default


def read_rrd(path: str | os.PathLike[str], index: str) -> RrdTable:
    """All rows of the recording in `path` on the timeline `index`."""
    require_rerun()
    from rerun.chunk import RrdReader

    store = RrdReader(str(path)).stream().collect()
    return RrdTable(store.reader(index=index).to_arrow_table(), index)
