"""The depthkit store: a zarr v3 group of atomically committed shards."""

from depthkit.store.format import FORMAT, FRAMES_PER_SHARD, VERSION
from depthkit.store.staging import publish, stage_copy, staging_dir
from depthkit.store.store import Shard, Store, StoreMeta, create_store, open_store, writable_store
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
