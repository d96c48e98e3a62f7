"""A local store read from its ``zarr.json`` files alone, without zarr.

``depthkit info`` is asked for often and should answer at once; importing zarr costs more
than everything else it does. For a local store this module reads what `summarize` needs
(the root's and the shards' attributes, which arrays a shard holds, the objects table's
thin flags, folder sizes, ``.staging/``) straight from the files, with the checks
`open_store` and `Shard` make and the same errors. Whatever it does not read exactly as
zarr would (foreign metadata, unknown codecs, bytes that do not decode) raises
`Unrecognized`, and the caller reads the store through zarr instead, so answers never differ.
It also holds what both readers share: `StoreMeta`, the root checks and folder sizes.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from depthkit.errors import CorruptDataError, StoreError, StoreNotFoundError, StoreVersionError
from depthkit.store import format as fmt
from depthkit.store.parking import Parked, parked_shards, stale_staging
from depthkit.store.schema import validate

__all__ = [
    "LocalShardMeta",
    "LocalStoreMeta",
    "ShardAttrs",
    "StoreMeta",
    "Unrecognized",
    "folder_bytes",
    "meta_from_attrs",
    "open_local_metadata",
    "require_local_root",
]

_GROUP_KEYS = frozenset({"zarr_format", "node_type", "attributes", "consolidated_metadata"})
_ARRAY_KEYS = frozenset({"shape", "data_type", "chunk_grid", "chunk_key_encoding", "fill_value", "codecs"})
# codecs zarr 3 knows by itself; an array naming another is left to zarr to judge
_KNOWN_CODECS = frozenset(
    {"bytes", "vlen-utf8", "vlen-bytes", "zstd", "blosc", "gzip", "crc32c", "transpose", "sharding_indexed"}
)
_COLUMN_TYPES = {"int32": "<i", "uint16": "<H", "float32": "<f", "bool": "?"}  # objects columns by zarr name


class Unrecognized(Exception):
    """The files hold something this reader does not read as zarr does: read through zarr."""


@dataclass(frozen=True)
class StoreMeta:
    height: int
    width: int
    depth_unit_m: float
    max_depth_m: float
    version: int = fmt.VERSION

    def to_attrs(self) -> dict[str, Any]:
        return {
            "format": fmt.FORMAT,
            "version": self.version,
            "height": self.height,
            "width": self.width,
            "depth_unit_m": self.depth_unit_m,
            "max_depth_m": self.max_depth_m,
        }


def meta_from_attrs(path: str, attrs: Any) -> StoreMeta:
    """The store's geometry from its root's depthkit attributes, after the format and version checks."""
    if not isinstance(attrs, dict) or attrs.get("format") != fmt.FORMAT:
        raise StoreError(f"{path}: not a depthkit store (no '{fmt.ATTRS_KEY}.format: {fmt.FORMAT}' attribute)")
    version = attrs.get("version")
    if isinstance(version, int) and version > fmt.VERSION:
        raise StoreVersionError(
            f"{path}: store format version {version} is newer than this depthkit reads "
            f"({fmt.VERSION}); upgrade depthkit"
        )
    validate(attrs, "store.schema.json", "root", path)
    if version != fmt.VERSION:
        raise StoreVersionError(
            f"{path}: store format version {version} needs migration: run 'depthkit migrate {path}'"
        )
    return StoreMeta(
        height=int(attrs["height"]),
        width=int(attrs["width"]),
        depth_unit_m=float(attrs["depth_unit_m"]),
        max_depth_m=float(attrs["max_depth_m"]),
        version=int(version),
    )


def is_local(path: str) -> bool:
    """Whether store `path` is a folder on this machine (a plain path or a ``file://`` URL)."""
    return "://" not in path or path.startswith("file://")


def local_path(path: str) -> Path:
    """The folder of the local store `path`."""
    return Path(path.removeprefix("file://"))


def require_local_root(path: str) -> Path:
    """The folder of the local store `path`; `StoreNotFoundError` unless it holds a ``zarr.json``."""
    local = local_path(path)
    if not (local / "zarr.json").is_file():
        what = "not a depthkit store (no zarr.json)" if local.exists() else "no such store"
        raise StoreNotFoundError(f"{path}: {what}")
    return local


def folder_bytes(root: Path) -> int:
    """Bytes of every file under `root` (a shard's size on disk)."""
    return sum(f.stat().st_size for f in root.rglob("*") if f.is_file())


# -- zarr.json, read as zarr reads it --------------------------------------------------
def _node(folder: Path) -> dict[str, Any] | None:
    """The zarr v3 metadata of `folder`, None where there is none (zarr skips such members)."""
    try:
        raw = (folder / "zarr.json").read_bytes()
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError:
        raise Unrecognized(folder) from None
    try:
        meta = json.loads(raw)
    except ValueError:
        raise Unrecognized(folder) from None
    if not isinstance(meta, dict) or meta.get("zarr_format") != 3 or meta.get("consolidated_metadata") is not None:
        raise Unrecognized(folder)
    if not isinstance(meta.get("attributes", {}), dict):
        raise Unrecognized(folder)
    if meta.get("node_type") == "group":
        if not set(meta) <= _GROUP_KEYS:
            raise Unrecognized(folder)
    elif meta.get("node_type") == "array":
        _check_array(folder, meta)
    else:
        raise Unrecognized(folder)
    return meta


def _codec_names(codecs: Any, folder: Path) -> list[str]:
    if not isinstance(codecs, list) or not all(isinstance(c, dict) and isinstance(c.get("name"), str) for c in codecs):
        raise Unrecognized(folder)
    names = [c["name"] for c in codecs]
    for c in codecs:
        if c["name"] == "sharding_indexed":
            config = c.get("configuration", {})
            _codec_names(config.get("codecs"), folder)
            _codec_names(config.get("index_codecs", [{"name": "bytes"}, {"name": "crc32c"}]), folder)
    if not set(names) <= _KNOWN_CODECS:
        raise Unrecognized(folder)
    return names


def _check_array(folder: Path, meta: dict[str, Any]) -> None:
    shape = meta.get("shape")
    if not set(meta) >= _ARRAY_KEYS or not isinstance(shape, list) or not all(isinstance(n, int) for n in shape):
        raise Unrecognized(folder)
    if meta.get("storage_transformers", []) != []:
        raise Unrecognized(folder)
    _codec_names(meta["codecs"], folder)


def _attrs(meta: dict[str, Any], folder: Path) -> dict[str, Any]:
    """The depthkit attributes of a group's metadata, empty if absent."""
    attrs = meta.get("attributes", {}).get(fmt.ATTRS_KEY, {})
    if not isinstance(attrs, dict):
        raise Unrecognized(folder)
    return attrs


def _members(folder: Path) -> dict[str, dict[str, Any]]:
    """Name -> metadata of the zarr groups and arrays directly under `folder`."""
    try:
        entries = sorted(os.listdir(folder))
    except OSError:
        raise Unrecognized(folder) from None
    out = {}
    for name in entries:
        if name == "zarr.json":
            continue
        meta = _node(folder / name)
        if meta is not None:
            out[name] = meta
    return out


# -- the objects table -----------------------------------------------------------------
def _column(folder: Path, dtype: str, where: str) -> list[Any]:
    """The values of a 1-d column written by ``write_objects`` (one chunk of bytes/vlen-utf8, zstd, crc32c)."""
    meta = _node(folder)
    if meta is None or meta["node_type"] != "array" or len(meta["shape"]) != 1:
        raise Unrecognized(folder)
    (n,) = meta["shape"]
    if n == 0:
        return []
    zarr_type = "string" if dtype == "str" else dtype
    grid, keys = meta["chunk_grid"], meta["chunk_key_encoding"]
    if meta["data_type"] != zarr_type or not isinstance(grid, dict) or not isinstance(keys, dict):
        raise Unrecognized(folder)
    chunk = grid.get("configuration", {}).get("chunk_shape")
    separator = keys.get("configuration", {}).get("separator", "/")
    if grid.get("name") != "regular" or not isinstance(chunk, list) or len(chunk) != 1 or chunk[0] < n:
        raise Unrecognized(folder)
    if keys.get("name") != "default" or separator not in ("/", "."):
        raise Unrecognized(folder)
    codecs = meta["codecs"]
    first = "vlen-utf8" if dtype == "str" else "bytes"
    if [c["name"] for c in codecs] != [first, "zstd", "crc32c"]:
        raise Unrecognized(folder)
    if codecs[0].get("configuration", {}).get("endian", "little") != "little":
        raise Unrecognized(folder)
    try:
        data = (folder / f"c{separator}0").read_bytes()
    except FileNotFoundError:  # never written: the fill value, as zarr reads it
        return [meta["fill_value"]] * n
    except OSError:
        raise Unrecognized(folder) from None
    return _decode(data, dtype, chunk[0], where, folder)[:n]


def _decode(data: bytes, dtype: str, count: int, where: str, folder: Path) -> list[Any]:
    import google_crc32c
    import zstandard

    if len(data) < 4:
        raise Unrecognized(folder)
    body = data[:-4]
    if google_crc32c.value(body) != int.from_bytes(data[-4:], "little"):
        # what `read_frames` says of the one chunk this column has
        raise CorruptDataError(
            f"{where}: frame 0 is damaged (CRC32C mismatch); 'depthkit check --deep' lists all damage"
        )
    try:
        raw = zstandard.ZstdDecompressor().decompress(body)
    except zstandard.ZstdError:
        raise Unrecognized(folder) from None
    if dtype == "str":
        return _vlen_utf8(raw, count, folder)
    code = _COLUMN_TYPES.get(dtype)
    if code is None or len(raw) != count * struct.calcsize(code):
        raise Unrecognized(folder)
    return [v for (v,) in struct.iter_unpack(code, raw)]


def _vlen_utf8(raw: bytes, count: int, folder: Path) -> list[str]:
    """numcodecs' VLenUTF8 layout: item count, then each item's length and bytes (little-endian u32)."""
    if len(raw) < 4 or int.from_bytes(raw[:4], "little") != count:
        raise Unrecognized(folder)
    out, at = [], 4
    try:
        for _ in range(count):
            size = int.from_bytes(raw[at : at + 4], "little")
            if at + 4 + size > len(raw):
                raise Unrecognized(folder)
            out.append(raw[at + 4 : at + 4 + size].decode("utf-8"))
            at += 4 + size
    except UnicodeDecodeError:
        raise Unrecognized(folder) from None
    if at != len(raw):
        raise Unrecognized(folder)
    return out


# -- the store -------------------------------------------------------------------------
class ShardAttrs:
    """What a shard's validated attributes say, for both readers (`Shard`, `LocalShardMeta`)."""

    attrs: dict[str, Any]

    @property
    def n_frames(self) -> int:
        return int(self.attrs["n_frames"])

    @property
    def kind(self) -> str:
        return str(self.attrs["source"]["kind"])

    @property
    def sequence(self) -> str:
        return str(self.attrs["sequence"])


class LocalShardMeta(ShardAttrs):
    """One committed shard as `summarize` sees it (the attributes `Shard` validates)."""

    def __init__(self, store: LocalStoreMeta, shard_id: str, attrs: dict[str, Any], root: str = fmt.SHARDS) -> None:
        self.store = store
        self.id = shard_id
        self.root = root
        self.folder = store.root / root / shard_id
        validate(attrs, "store.schema.json", "shard", f"{store.path}/{root}/{shard_id}")
        self.attrs = attrs
        self._members = _members(self.folder)

    def has(self, name: str) -> bool:
        member = self._members.get(name)
        return member is not None and member["node_type"] == "array"

    def labeled_frames(self) -> int:
        """Frames with at least one thin instance, every column of the objects table checked as zarr reads it."""
        table = self._members.get("objects")
        if table is None or table["node_type"] != "group":
            return 0
        where = f"{self.store.path}/{self.root}/{self.id}/objects"
        columns = {
            name: _column(self.folder / "objects" / name, dtype, f"{where}/{name}")
            for name, dtype in fmt.OBJECT_COLUMNS.items()
        }
        frames, thin = columns["frame"], columns["thin"]
        if not frames:
            return 0
        if len(thin) != len(frames):
            raise Unrecognized(self.folder)
        return len({f for f, t in zip(frames, thin, strict=True) if t})

    def nbytes_stored(self) -> int:
        return folder_bytes(self.folder)


class LocalStoreMeta:
    """A local store's metadata: what ``depthkit info`` reports, from the JSON files alone."""

    def __init__(self, path: str, root: Path, meta: StoreMeta) -> None:
        self.path = path
        self.root = root
        self.meta = meta

    def shard_ids(self, root: str = fmt.SHARDS) -> list[str]:
        """Committed shards of `root`, sorted, as `Store.shard_ids` lists them."""
        group = _node(self.root / root)
        if group is None:
            if any((self.root / root / name).exists() for name in (".zgroup", ".zarray", ".zattrs")):
                raise Unrecognized(self.root / root)  # a zarr v2 group: zarr would open it
            return []
        if group["node_type"] != "group":
            raise Unrecognized(self.root / root)
        ids = []
        for name, member in _members(self.root / root).items():
            if member["node_type"] != "group":
                raise Unrecognized(self.root / root / name)
            if _attrs(member, self.root / root / name).get("complete") is True:
                ids.append(name)
        return sorted(ids)

    def shards(self) -> Iterator[LocalShardMeta]:
        for sid in self.shard_ids():
            yield self.shard(sid)

    def shard(self, shard_id: str, root: str = fmt.SHARDS) -> LocalShardMeta:
        """A shard `shard_ids(root)` listed (frame shards or episode shards)."""
        meta = _node(self.root / root / shard_id)
        if meta is None or meta["node_type"] != "group":
            raise Unrecognized(self.root / root / shard_id)
        return LocalShardMeta(self, shard_id, dict(_attrs(meta, self.root / root / shard_id)), root)

    def datapoint_sets(self) -> dict[str, int]:
        """Name -> datapoints of each datapoint set, as zarr lists them (one being swapped in left out)."""
        folder = self.root / fmt.DATAPOINTS
        group = _node(folder)
        if group is None:
            return {}
        if group["node_type"] != "group":
            raise Unrecognized(folder)
        out = {}
        for name, member in _members(folder).items():
            if member["node_type"] != "group":
                continue
            attrs = _attrs(member, folder / name)
            if attrs.get("complete") is not False:
                n = attrs.get("n", 0)
                if not isinstance(n, int):
                    raise Unrecognized(folder / name)
                out[name] = n
        return out

    def stale_staging(self) -> list[str]:
        return stale_staging(self.root)

    def unfinished(self) -> list[Any]:
        return []  # local stores commit by rename: what killed writers leave is in .staging

    def parked(self) -> list[Parked]:
        return parked_shards(self.root)


def open_local_metadata(path: str) -> LocalStoreMeta:
    """The local store `path` for reading its metadata, with `open_store`'s checks and errors."""
    root = require_local_root(path)
    node = _node(root)
    if node is None or node["node_type"] != "group":
        raise Unrecognized(root)
    return LocalStoreMeta(path, root, meta_from_attrs(path, node.get("attributes", {}).get(fmt.ATTRS_KEY)))
