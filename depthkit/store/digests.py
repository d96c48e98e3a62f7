"""Digests that bind every array's bytes to its place: shard, array and block.

A chunk's CRC32C says its bytes are intact, not that they are the bytes that belong
there: a depth file swapped between two shards, or with a shard's instances, passes every
chunk check, and a deleted file reads as fill values. So each shard records, under
``digests`` in its attributes, one CRC32C per block of every array (a zarr shard file of a
frame array, a chunk of any other array), computed over the block's place
(``<root>/<shard>/<array>#<block>``), its shard index and the CRC32C that ends each of its
chunks, or a marker where no file is. Computing one reads only the indexes and the last
four bytes of each chunk, never the data; a reader that fetched a whole zarr shard checks
its digest from the bytes in hand.
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import Sequence
from math import prod
from pathlib import Path
from typing import Any

import google_crc32c
import numpy as np
import zarr
from zarr.abc.store import ByteRequest, RangeByteRequest, SuffixByteRequest
from zarr.core.buffer import default_buffer_prototype
from zarr.core.sync import sync

from depthkit.errors import CorruptDataError
from depthkit.store import format as fmt

__all__ = [
    "array_paths",
    "block_digest",
    "block_digests",
    "block_key",
    "digest_from_shard_bytes",
    "mismatch",
    "n_blocks",
    "place",
    "shard_digests",
    "verify_blocks",
    "with_digests",
]

_EMPTY = 2**64 - 1
_MISSING = b"\x00missing"


def place(root: str, shard_id: str, name: str) -> str:
    """The place an array's digests are bound to: ``<root>/<shard>/<array>``."""
    return f"{root}/{shard_id}/{name}"


def block_digest(where: str, block: int, index: bytes | None, tails: bytes = b"") -> str:
    """The digest of one block: its place, then its index and chunk CRCs (None: no file there)."""
    crc = google_crc32c.Checksum(f"{where}#{block}".encode())
    crc.update(_MISSING if index is None else b"\x01" + index + tails)
    return crc.digest().hex()


def _sharding(arr: zarr.Array) -> Any | None:
    meta: Any = arr.metadata
    codecs = list(getattr(meta, "codecs", None) or ())
    if len(codecs) == 1 and type(codecs[0]).__name__ == "ShardingCodec":
        return codecs[0]
    return None


def _ends_in_crc(codecs: Any) -> bool:
    names = [type(c).__name__ for c in codecs]
    return bool(names) and names[-1] == "Crc32cCodec"


def n_blocks(arr: zarr.Array) -> int:
    """Blocks of `arr`: zarr shard files of a sharded array, chunks of any other."""
    grid = arr.shards if arr.shards is not None else arr.chunks
    return prod(-(-s // c) for s, c in zip(arr.shape, grid, strict=True))


def block_key(arr: zarr.Array, block: int) -> str:
    """The store key of block `block` (in C order of the shard or chunk grid)."""
    grid = arr.shards if arr.shards is not None else arr.chunks
    coords = np.unravel_index(block, tuple(-(-s // c) for s, c in zip(arr.shape, grid, strict=True)))
    meta: Any = arr.metadata
    key = str(meta.encode_chunk_key(tuple(int(c) for c in coords)))
    return f"{arr.path}/{key}" if arr.path else key


def _index_layout(sharding: Any, arr: zarr.Array) -> tuple[int, bool]:
    """(bytes of a shard index, whether it sits at the end of the shard file)."""
    assert arr.shards is not None
    inner = prod(s // c for s, c in zip(arr.shards, sharding.chunk_shape, strict=True))
    size = 16 * inner + (4 if _ends_in_crc(sharding.index_codecs) else 0)
    at_end = str(getattr(sharding.index_location, "value", sharding.index_location)) == "end"
    return size, at_end


def _entries(index: bytes, crc_tail: bool) -> list[tuple[int, int]]:
    """(offset, nbytes) of each written chunk an index names."""
    body = index[: len(index) - 4] if crc_tail else index
    pairs = np.frombuffer(body[: len(body) // 16 * 16], dtype="<u8").reshape(-1, 2)
    written = pairs[pairs[:, 0] != np.uint64(_EMPTY)]
    return list(zip(written[:, 0].tolist(), written[:, 1].tolist(), strict=True))


def digest_from_shard_bytes(arr: zarr.Array, where: str, block: int, raw: bytes | memoryview | None) -> str:
    """The digest of a sharded block from its whole file, as `block_digests` computes it from parts."""
    sharding = _sharding(arr)
    assert sharding is not None
    if raw is None:
        return block_digest(where, block, None)
    data = memoryview(raw).cast("B")  # slices of it are not copies
    size, at_end = _index_layout(sharding, arr)
    if len(data) < size:
        return block_digest(where, block, bytes(data))
    index = bytes(data[len(data) - size :] if at_end else data[:size])
    tails = b""
    if _ends_in_crc(sharding.codecs):
        entries = _entries(index, _ends_in_crc(sharding.index_codecs))
        tails = b"".join(bytes(data[max(0, o + n - 4) : o + n]) for o, n in entries)
    return block_digest(where, block, index, tails)


async def _get(zs: Any, key: str, request: ByteRequest | None) -> bytes | None:
    buf = await zs.get(key, prototype=default_buffer_prototype(), byte_range=request)
    return None if buf is None else bytes(buf.to_bytes())


def _local_file(arr: zarr.Array, key: str) -> Path | None:
    """The file of `key` where `arr` lives in a local folder (read with one open, not a thread per range)."""
    if isinstance(arr.store, zarr.storage.LocalStore):
        return Path(arr.store.root) / key
    return None


def _local_sharded_block(path: Path, where: str, block: int, size: int, at_end: bool, crcs: tuple[bool, bool]) -> str:
    """`_sharded_block` for a local file: the index and the chunk tails by ``pread`` on one descriptor."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except (FileNotFoundError, NotADirectoryError):
        return block_digest(where, block, None)
    try:
        length = os.fstat(fd).st_size
        if length < size:
            return block_digest(where, block, os.pread(fd, length, 0))
        index = os.pread(fd, size, length - size if at_end else 0)
        tails = b""
        if crcs[0]:
            ends = [(max(0, o + n - 4), o + n) for o, n in _entries(index, crcs[1])]
            tails = b"".join(os.pread(fd, stop - start, start) for start, stop in ends)
        return block_digest(where, block, index, tails)
    finally:
        os.close(fd)


async def _sharded_block(arr: zarr.Array, sharding: Any, where: str, block: int) -> str:
    key = block_key(arr, block)
    size, at_end = _index_layout(sharding, arr)
    local = _local_file(arr, key)
    if local is not None:
        crcs = (_ends_in_crc(sharding.codecs), _ends_in_crc(sharding.index_codecs))
        return _local_sharded_block(local, where, block, size, at_end, crcs)
    index = await _get(arr.store, key, SuffixByteRequest(size) if at_end else RangeByteRequest(0, size))
    if index is None:
        return block_digest(where, block, None)
    tails = b""
    if _ends_in_crc(sharding.codecs) and len(index) == size:
        entries = _entries(index, _ends_in_crc(sharding.index_codecs))
        ranges: list[tuple[str, ByteRequest | None]] = [
            (key, RangeByteRequest(max(0, o + n - 4), o + n)) for o, n in entries
        ]
        try:
            parts = await arr.store.get_partial_values(default_buffer_prototype(), ranges) if ranges else []
        except (OSError, ValueError):  # an index pointing beyond its file: damage, reported as a mismatch
            parts = []
        tails = b"".join(b"" if p is None else bytes(p.to_bytes()) for p in parts)
    return block_digest(where, block, index, tails)


async def _chunk_block(arr: zarr.Array, where: str, block: int, crc_tail: bool) -> str:
    data = await _get(arr.store, block_key(arr, block), SuffixByteRequest(4) if crc_tail else None)
    return block_digest(where, block, data)


def block_digests(arr: zarr.Array, where: str, blocks: Sequence[int] | None = None) -> list[str]:
    """The digests of `blocks` of `arr` (default: all), bound to its place `where` (see `place`)."""
    sharding = _sharding(arr)
    meta: Any = arr.metadata
    crc_tail = _ends_in_crc(getattr(meta, "codecs", ()))
    todo = list(range(n_blocks(arr))) if blocks is None else list(blocks)

    async def every() -> list[str]:
        if sharding is not None:
            return list(await asyncio.gather(*[_sharded_block(arr, sharding, where, b) for b in todo]))
        return list(await asyncio.gather(*[_chunk_block(arr, where, b, crc_tail) for b in todo]))

    return sync(every()) if todo else []


def verify_blocks(
    arr: zarr.Array, where: str, label: str, expected: Sequence[str] | dict[int, str], blocks: Sequence[int]
) -> None:
    """Raise `CorruptDataError` naming `label` (shard and array) unless `blocks` match `expected`.

    `expected` holds every block's digest (its count is checked too) or those of `blocks` only.
    """
    if not isinstance(expected, dict) and len(expected) != n_blocks(arr):
        raise CorruptDataError(
            f"{label}: holds {n_blocks(arr)} block(s), its digests name {len(expected)}; "
            "'depthkit check' lists all damage"
        )
    found = block_digests(arr, where, blocks)
    bad = [b for b, got in zip(blocks, found, strict=True) if got != expected[b]]
    if bad:
        raise mismatch(label, bad, (arr.shards[0], arr.shape[0]) if arr.shards is not None else None)


def array_paths(group: zarr.Group, prefix: str = "") -> list[str]:
    """Paths of every array of `group`, those of its subgroups (``objects/``) included."""
    names = [prefix + name for name, _ in group.arrays()]
    for name, sub in group.groups():
        names += array_paths(sub, f"{prefix}{name}/")
    return sorted(names)


def shard_digests(group: zarr.Group, root: str, shard_id: str) -> dict[str, list[str]]:
    """The digests of every array of the shard built in `group`, bound to ``<root>/<shard_id>``."""
    out = {}
    for name in array_paths(group):
        arr = group[name]
        assert isinstance(arr, zarr.Array)
        out[name] = block_digests(arr, place(root, shard_id, name))
    return out


def with_digests(
    attrs: dict[str, Any], group: zarr.Group, root: str, shard_id: str, replaced: set[str], *, whole: bool
) -> dict[str, Any]:
    """A rewritten shard's attributes `attrs` with the digests of the shard built in `group`.

    `whole`: `group` holds the whole new shard (a local staging copy); else only the new
    arrays (an object store's lease), and the digests of the arrays kept are kept.
    """
    new = shard_digests(group, root, shard_id)
    if not whole:
        old = attrs.get(fmt.DIGESTS, {})
        new = {name: d for name, d in old.items() if name.split("/")[0] not in replaced} | new
    return {**attrs, fmt.DIGESTS: new}


def mismatch(where: str, blocks: list[int], frames: tuple[int, int] | None = None) -> CorruptDataError:
    """The error of blocks whose bytes are not this array's: swapped, replaced or missing.

    `frames` (frames per block, frames in all) names sharded blocks by their frames.
    """
    if frames is not None:
        per, total = frames
        what = "frames " + ", ".join(f"{b * per}-{min((b + 1) * per, total) - 1}" for b in blocks[:3])
    else:
        what = "chunk(s) " + ", ".join(str(b) for b in blocks[:3])
    more = f" and {len(blocks) - 3} more" if len(blocks) > 3 else ""
    return CorruptDataError(
        f"{where}: {what}{more} are not this array's data (digest mismatch: file swapped, replaced or missing); "
        "'depthkit check' lists all damage"
    )
