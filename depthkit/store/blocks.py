"""Reading whole zarr shards (64 frames) in one request, fast, and verifying every byte.

zarr-python spends about a millisecond of Python per inner chunk, which caps frame reads
far below what decompression allows. For arrays written by depthkit (sharding codec with
a ``bytes`` + ``zstd`` (or ``blosc``) [+ ``crc32c``] inner chain and the index at the end,
as the zarr v3 sharding spec defines it), this module fetches the shard object once,
checks its index CRC32C, and decompresses the frames directly, checking each frame's
CRC32C first (format version 2 stores one per frame). Any other layout falls back to
zarr, so foreign or future arrays still read correctly, only slower. Damaged bytes, on
either path, raise `CorruptDataError` naming the array and the frame.
"""

from __future__ import annotations

from typing import Any

import google_crc32c
import numcodecs
import numcodecs.blosc
import numcodecs.zstd
import numpy as np
import zarr
from zarr.core.buffer import cpu, default_buffer_prototype
from zarr.core.sync import sync

from depthkit.errors import CorruptDataError
from depthkit.store.digests import digest_from_shard_bytes, mismatch, verify_blocks

__all__ = [
    "EncodedBlock",
    "checksummed",
    "fast_layout",
    "read_block",
    "read_encoded_block",
    "read_frames",
    "write_block",
]

_EMPTY = np.uint64(2**64 - 1)
_FAST_INNER = (["BytesCodec", "BloscCodec"], ["BytesCodec", "ZstdCodec"])
_DECODE_ERRORS = (ValueError, RuntimeError, TypeError, IndexError)  # what zarr and numcodecs raise on bad bytes


def _codec_names(codecs: Any) -> list[str]:
    return [type(c).__name__ for c in codecs]


def checksummed(arr: zarr.Array) -> bool:
    """Whether every chunk of `arr` carries a CRC32C (the inner chain ends in ``crc32c``)."""
    meta: Any = arr.metadata
    codecs = list(getattr(meta, "codecs", None) or ())
    if len(codecs) == 1 and type(codecs[0]).__name__ == "ShardingCodec":
        codecs = list(codecs[0].codecs)
    return bool(codecs) and type(codecs[-1]).__name__ == "Crc32cCodec"


def _damaged(where: str, frame: int | str, what: str) -> CorruptDataError:
    return CorruptDataError(f"{where}: frame {frame} is damaged ({what}); 'depthkit check --deep' lists all damage")


def _inner_codec(arr: zarr.Array) -> Any:
    """The compressor inside the sharding codec of a `fast_layout` array."""
    meta: Any = arr.metadata
    return meta.codecs[0].codecs[1]


def fast_layout(arr: zarr.Array) -> bool:
    """Whether `arr` uses the layout that `read_block` decodes itself."""
    meta: Any = arr.metadata
    codecs = getattr(meta, "codecs", None)
    if not codecs or len(codecs) != 1 or type(codecs[0]).__name__ != "ShardingCodec":
        return False
    sharding = codecs[0]
    inner = _codec_names(sharding.codecs)
    if inner[-1:] == ["Crc32cCodec"]:
        inner = inner[:-1]
    index = _codec_names(sharding.index_codecs)
    if inner not in _FAST_INNER or index != [
        "BytesCodec",
        "Crc32cCodec",
    ]:
        return False
    if str(getattr(sharding.index_location, "value", sharding.index_location)) != "end":
        return False
    endian = getattr(sharding.codecs[0], "endian", None)
    if endian is not None and str(getattr(endian, "value", endian)) != "little":
        return False
    if inner[1] == "ZstdCodec" and sharding.codecs[1].checksum:
        return False
    chunk = tuple(sharding.chunk_shape)
    shard = tuple(arr.shards or ())
    return bool(shard) and chunk[0] == 1 and chunk[1:] == shard[1:] == tuple(arr.shape[1:])


def _shard_key(arr: zarr.Array, shard_index: int) -> str:
    coords = [str(shard_index)] + ["0"] * (len(arr.shape) - 1)
    return f"{arr.path}/c/" + "/".join(coords) if arr.path else "c/" + "/".join(coords)


class EncodedBlock:
    """The frames of one zarr shard, kept compressed; `decode` unpacks one frame at a time.

    A loader that holds blocks this way keeps about a third of the memory of decoded
    frames, and each frame is decoded into a small buffer that stays in the CPU cache
    while it is used, instead of a whole block going out to memory and back.
    """

    def __init__(
        self,
        frame_shape: tuple[int, ...],
        dtype: np.dtype[Any],
        fill_value: Any,
        *,
        raw: np.ndarray | None = None,
        index: np.ndarray | None = None,
        zstd: bool = False,
        decoded: np.ndarray | None = None,
        n_frames: int = 0,
        crc: bool = False,
        where: str = "array",
        first_frame: int = 0,
    ) -> None:
        self.frame_shape = frame_shape
        self.dtype = dtype
        self.fill_value = fill_value
        self._raw = raw
        self._index = index
        self._zstd = numcodecs.Zstd() if zstd else None
        self._decoded = decoded
        self.n_frames = len(decoded) if decoded is not None else n_frames
        self._crc = crc
        self.where = where
        self.first_frame = first_frame  # the shard's frame number of frame 0 of this block

    def __len__(self) -> int:
        return self.n_frames

    @property
    def nbytes(self) -> int:
        """Bytes held: the compressed shard (or the decoded frames of a foreign layout)."""
        return int((self._decoded if self._decoded is not None else self._raw).nbytes)  # type: ignore[union-attr]

    def decode(self, j: int, out: np.ndarray | None = None) -> np.ndarray:
        """Frame `j` of the block, into `out` (C-contiguous, the frame's shape and dtype) if given."""
        if not 0 <= j < self.n_frames:
            raise IndexError(f"frame {j} is beyond a block of {self.n_frames}")
        if out is None:
            out = np.empty(self.frame_shape, dtype=self.dtype)
        if self._decoded is not None:
            np.copyto(out, self._decoded[j])
            return out
        assert self._raw is not None and self._index is not None
        offset, nbytes = self._index[j]
        if offset == _EMPTY:
            out[...] = self.fill_value
            return out
        encoded = self._raw[int(offset) : int(offset + nbytes)]
        frame = self.first_frame + j
        if self._crc:
            if len(encoded) < 4:
                raise _damaged(self.where, frame, "chunk shorter than its checksum")
            encoded, stored = encoded[:-4], encoded[-4:]
            if google_crc32c.value(encoded) != int.from_bytes(stored.tobytes(), "little"):
                raise _damaged(self.where, frame, "CRC32C mismatch")
        try:
            if self._zstd is not None:
                self._zstd.decode(encoded, out=out)
            else:
                numcodecs.blosc.decompress(encoded, out)
        except _DECODE_ERRORS as exc:
            raise _damaged(self.where, frame, f"does not decompress: {exc}") from None
        return out

    def decode_all(self) -> np.ndarray:
        out = np.empty((self.n_frames, *self.frame_shape), dtype=self.dtype)
        for j in range(self.n_frames):
            self.decode(j, out[j])
        return out


def read_encoded_block(
    arr: zarr.Array, shard_index: int, where: str | None = None, digest: tuple[str, str] | None = None
) -> EncodedBlock:
    """Zarr shard `shard_index` of `arr` as fetched, frames still compressed.

    The shard index's CRC32C and bounds are checked here, each frame's checksum when it is
    decoded; `where` names the array in errors (default: its path in the store). `digest`,
    (the array's place, the block's recorded digest), is checked against the fetched bytes,
    so a file swapped, replaced or deleted is an error (`depthkit.store.digests`).
    """
    assert arr.shards is not None
    where = where or arr.path or "array"
    per = arr.shards[0]
    start = shard_index * per
    stop = min(start + per, arr.shape[0])
    if stop <= start:
        raise IndexError(f"shard {shard_index} is beyond {arr.shape[0]} frames")
    frame_shape = tuple(arr.shape[1:])
    dtype = np.dtype(arr.dtype.to_native_dtype() if hasattr(arr.dtype, "to_native_dtype") else arr.dtype)
    if not fast_layout(arr):
        if digest is not None:
            verify_blocks(arr, digest[0], where, {shard_index: digest[1]}, [shard_index])
        frames = read_frames(arr, start, stop, where)
        return EncodedBlock(frame_shape, dtype, arr.fill_value, decoded=frames, where=where, first_frame=start)
    buf = sync(arr.store.get(_shard_key(arr, shard_index), prototype=default_buffer_prototype()))
    if digest is not None and buf is None and digest_from_shard_bytes(arr, digest[0], shard_index, None) != digest[1]:
        raise mismatch(where, [shard_index], (per, arr.shape[0]))
    if buf is None:  # shard never written: all fill value
        return EncodedBlock(
            frame_shape, dtype, arr.fill_value, decoded=np.full((stop - start, *frame_shape), arr.fill_value, dtype)
        )
    raw = np.asarray(buf.as_numpy_array()).view(np.uint8).reshape(-1)  # no copy: frames decode from views
    frames_here = f"{start}-{stop - 1}"
    index_size = 16 * per
    if len(raw) < index_size + 4:
        raise _damaged(where, frames_here, f"shard object of {len(raw)} bytes is shorter than its index")
    index_bytes = raw[len(raw) - index_size - 4 : len(raw) - 4]
    if google_crc32c.value(index_bytes) != int.from_bytes(raw[-4:].tobytes(), "little"):
        raise _damaged(where, frames_here, "shard index CRC32C mismatch")
    index = np.frombuffer(raw.data, dtype="<u8", count=2 * per, offset=len(raw) - index_size - 4).reshape(per, 2)
    used = index[: stop - start]
    filled = used[:, 0] != _EMPTY
    data_end = np.uint64(len(raw) - index_size - 4)
    if filled.any() and bool((used[filled, 0] + used[filled, 1] > data_end).any()):
        raise _damaged(where, frames_here, "shard index points beyond the data")
    if digest is not None and digest_from_shard_bytes(arr, digest[0], shard_index, raw.data) != digest[1]:
        raise mismatch(where, [shard_index], (per, arr.shape[0]))  # intact bytes, but not this array's
    zstd = type(_inner_codec(arr)).__name__ == "ZstdCodec"
    return EncodedBlock(
        frame_shape,
        dtype,
        arr.fill_value,
        raw=raw,
        index=used,
        zstd=zstd,
        n_frames=stop - start,
        crc=checksummed(arr),
        where=where,
        first_frame=start,
    )


def read_frames(arr: zarr.Array, start: int, stop: int, where: str | None = None) -> np.ndarray:
    """``arr[start:stop]`` through zarr, with damaged bytes raised as `CorruptDataError`.

    zarr checks the checksums itself but says only that one failed; on failure the frames
    are read one at a time to name the first damaged one.
    """
    where = where or arr.path or "array"
    try:
        return np.asarray(arr[start:stop])
    except _DECODE_ERRORS as exc:
        first = f"{start}-{stop - 1}" if stop - start > 1 else str(start)
        if arr.ndim >= 1 and stop - start > 1:
            for i in range(start, min(stop, arr.shape[0])):
                try:
                    arr[i : i + 1]
                except _DECODE_ERRORS:
                    first = str(i)
                    break
        what = "CRC32C mismatch" if "checksum do not match" in str(exc) else str(exc).split(". ")[0]
        raise _damaged(where, first, what) from None


def read_block(arr: zarr.Array, shard_index: int, where: str | None = None) -> np.ndarray:
    """Frames of zarr shard `shard_index` of `arr` (the last one may be shorter)."""
    return read_encoded_block(arr, shard_index, where).decode_all()


def write_block(arr: zarr.Array, shard_index: int, frames: np.ndarray) -> None:
    """Write frames as zarr shard `shard_index` of `arr`, whole, in one request.

    The caller owns that shard (depthkit writers own whole shards) and `arr` already has
    the shape that includes it.
    """
    assert arr.shards is not None
    per = arr.shards[0]
    start = shard_index * per
    if len(frames) > per or start + len(frames) > arr.shape[0]:
        raise IndexError(f"{len(frames)} frames do not fit shard {shard_index} of {arr.shape}")
    if not fast_layout(arr):
        arr[start : start + len(frames)] = frames
        return
    codec = _inner_codec(arr)
    if type(codec).__name__ == "ZstdCodec":

        def encode(frame: np.ndarray) -> bytes:
            return bytes(numcodecs.zstd.compress(frame, int(codec.level)))
    else:
        cname = str(getattr(codec.cname, "value", codec.cname)).encode()
        shuffle = {"noshuffle": 0, "shuffle": 1, "bitshuffle": 2}[str(getattr(codec.shuffle, "value", codec.shuffle))]

        def encode(frame: np.ndarray) -> bytes:
            return bytes(numcodecs.blosc.compress(frame, cname, int(codec.clevel), shuffle, int(codec.blocksize)))

    crc = checksummed(arr)
    parts: list[bytes] = []
    index = np.full((per, 2), _EMPTY, dtype="<u8")
    offset = 0
    for j, frame in enumerate(np.ascontiguousarray(frames)):
        enc = encode(frame)
        parts.append(enc)
        size = len(enc)
        if crc:
            parts.append(google_crc32c.value(enc).to_bytes(4, "little"))
            size += 4
        index[j] = (offset, size)
        offset += size
    index_bytes = index.tobytes()
    index_crc = np.uint32(google_crc32c.value(index_bytes)).tobytes()
    payload = b"".join([*parts, index_bytes, index_crc])
    buf = cpu.Buffer.from_bytes(payload)
    sync(arr.store.set(_shard_key(arr, shard_index), buf))
