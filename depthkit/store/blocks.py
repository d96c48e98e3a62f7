"""Reading whole zarr shards (64 frames) in one request, fast.

zarr-python spends about a millisecond of Python per inner chunk, which caps frame reads
far below what decompression allows. For arrays written by depthkit (sharding codec with
a ``bytes`` + ``blosc`` inner chain and the index at the end, as the zarr v3 sharding spec
defines it), this module fetches the shard object once, reads its index and decompresses
the frames directly. Any other layout falls back to zarr, so foreign or future arrays still
read correctly, only slower.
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

__all__ = ["EncodedBlock", "fast_layout", "read_block", "read_encoded_block", "write_block"]

_EMPTY = np.uint64(2**64 - 1)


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
    inner = [type(c).__name__ for c in sharding.codecs]
    index = [type(c).__name__ for c in sharding.index_codecs]
    if inner not in (["BytesCodec", "BloscCodec"], ["BytesCodec", "ZstdCodec"]) or index != [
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
    ) -> None:
        self.frame_shape = frame_shape
        self.dtype = dtype
        self.fill_value = fill_value
        self._raw = raw
        self._index = index
        self._zstd = numcodecs.Zstd() if zstd else None
        self._decoded = decoded
        self.n_frames = len(decoded) if decoded is not None else n_frames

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
        if self._zstd is not None:
            self._zstd.decode(encoded, out=out)
        else:
            numcodecs.blosc.decompress(encoded, out)
        return out

    def decode_all(self) -> np.ndarray:
        out = np.empty((self.n_frames, *self.frame_shape), dtype=self.dtype)
        for j in range(self.n_frames):
            self.decode(j, out[j])
        return out


def read_encoded_block(arr: zarr.Array, shard_index: int) -> EncodedBlock:
    """Zarr shard `shard_index` of `arr` as fetched, frames still compressed."""
    assert arr.shards is not None
    per = arr.shards[0]
    start = shard_index * per
    stop = min(start + per, arr.shape[0])
    if stop <= start:
        raise IndexError(f"shard {shard_index} is beyond {arr.shape[0]} frames")
    frame_shape = tuple(arr.shape[1:])
    dtype = np.dtype(arr.dtype.to_native_dtype() if hasattr(arr.dtype, "to_native_dtype") else arr.dtype)
    if not fast_layout(arr):
        return EncodedBlock(frame_shape, dtype, arr.fill_value, decoded=np.asarray(arr[start:stop]))
    buf = sync(arr.store.get(_shard_key(arr, shard_index), prototype=default_buffer_prototype()))
    if buf is None:  # shard never written: all fill value
        return EncodedBlock(
            frame_shape, dtype, arr.fill_value, decoded=np.full((stop - start, *frame_shape), arr.fill_value, dtype)
        )
    raw = np.asarray(buf.as_numpy_array()).view(np.uint8).reshape(-1)  # no copy: frames decode from views
    index = np.frombuffer(raw.data, dtype="<u8", count=2 * per, offset=len(raw) - 16 * per - 4).reshape(per, 2)
    zstd = type(_inner_codec(arr)).__name__ == "ZstdCodec"
    return EncodedBlock(
        frame_shape, dtype, arr.fill_value, raw=raw, index=index[: stop - start], zstd=zstd, n_frames=stop - start
    )


def read_block(arr: zarr.Array, shard_index: int) -> np.ndarray:
    """Frames of zarr shard `shard_index` of `arr` (the last one may be shorter)."""
    return read_encoded_block(arr, shard_index).decode_all()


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

    parts: list[bytes] = []
    index = np.full((per, 2), _EMPTY, dtype="<u8")
    offset = 0
    for j, frame in enumerate(np.ascontiguousarray(frames)):
        enc = encode(frame)
        parts.append(enc)
        index[j] = (offset, len(enc))
        offset += len(enc)
    index_bytes = index.tobytes()
    crc = np.uint32(google_crc32c.value(index_bytes)).tobytes()
    payload = b"".join([*parts, index_bytes, crc])
    buf = cpu.Buffer.from_bytes(payload)
    sync(arr.store.set(_shard_key(arr, shard_index), buf))
