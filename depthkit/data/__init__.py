"""Splits, exports and PyTorch loading from stored shards."""

from depthkit.data.dataset import ExportDataset, StoreDataset, flip_item
from depthkit.data.errors import DataError
from depthkit.data.export import export_split, open_export
from depthkit.data.loader import Backend, ThreadLoader, make_loader
from depthkit.data.normalize import INVALID_VALUE, normalize_depth
from depthkit.data.sampler import DistributedShardAwareSampler, ShardAwareSampler
from depthkit.data.splits import Split, load_split, make_split, split_names, split_table

__all__ = [
    "INVALID_VALUE",
    "Backend",
    "DataError",
    "DistributedShardAwareSampler",
    "ExportDataset",
    "ShardAwareSampler",
    "Split",
    "StoreDataset",
    "ThreadLoader",
    "export_split",
    "flip_item",
    "load_split",
    "make_loader",
    "make_split",
    "normalize_depth",
    "open_export",
    "split_names",
    "split_table",
]
