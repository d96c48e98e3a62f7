"""The depthkit store: a zarr v3 group of atomically committed shards.

The names below load on first use, so that a light module of the package
(``depthkit.store.metadata``, what ``depthkit info`` reads a local store with) can be
imported without zarr.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from depthkit.store.format import FORMAT, FRAMES_PER_SHARD, VERSION
    from depthkit.store.shard import Shard
    from depthkit.store.staging import publish, stage_copy, staging_dir
    from depthkit.store.store import Store, StoreMeta, create_store, open_store, writable_store
    from depthkit.store.writer import FRAME_CODEC, ShardWriter, Source, quantize_depth

__all__ = [
    "FORMAT",
    "FRAMES_PER_SHARD",
    "FRAME_CODEC",
    "VERSION",
    "Shard",
    "ShardWriter",
    "Source",
    "Store",
    "StoreMeta",
    "create_store",
    "open_store",
    "publish",
    "quantize_depth",
    "stage_copy",
    "staging_dir",
    "writable_store",
]

_HOME = {
    "FORMAT": "format",
    "FRAMES_PER_SHARD": "format",
    "VERSION": "format",
    "publish": "staging",
    "stage_copy": "staging",
    "staging_dir": "staging",
    "Shard": "shard",
    "Store": "store",
    "StoreMeta": "store",
    "create_store": "store",
    "open_store": "store",
    "writable_store": "store",
    "FRAME_CODEC": "writer",
    "ShardWriter": "writer",
    "Source": "writer",
    "quantize_depth": "writer",
}


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f"{__name__}.{home}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
