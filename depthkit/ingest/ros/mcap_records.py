"""The MCAP records depthkit parses itself, checked as they are read.

Both readers that go past the MCAP libraries build on these: the indexed reader that leaves a
damaged chunk out (`depthkit.ingest.ros.mcap_chunks`) and the walk of a file cut short
(``--recover``, `depthkit.ingest.ros.recover`). Records are ``opcode u8, length u64,
content``; a chunk (0x06) holds schema (0x03), channel (0x04) and message (0x05) records,
compressed as ``""``, ``zstd`` or ``lz4``; a message index record (0x07) after it lists the
log time and offset of each of one channel's messages in it. Sizes are checked before
anything is allocated.
"""

from __future__ import annotations

import contextlib
import struct
import zlib
from collections.abc import Iterator

__all__ = [
    "MAGIC",
    "MAX_CHUNK",
    "OP_CHANNEL",
    "OP_CHUNK",
    "OP_FOOTER",
    "OP_MESSAGE",
    "OP_MESSAGE_INDEX",
    "OP_SCHEMA",
    "RECORD",
    "chunk_records",
    "chunk_span",
    "message_fields",
    "message_index_times",
]

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK = 1 << 32  # no chunk of a depth recording comes near: a larger size is damage
RECORD = struct.Struct("<BQ")  # opcode, content length
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX = 0x02, 0x03, 0x04, 0x05, 0x06, 0x07
_KEPT = (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE)
_CHUNK = struct.Struct("<QQQII")  # start time, end time, uncompressed size, CRC, compression length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_INDEX = struct.Struct("<HI")  # channel id, byte length of the entries
_INDEX_ENTRY = struct.Struct("<QQ")  # log time, offset into the chunk


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    """As much of a chunk's records as `data` (possibly cut short) holds, at most `size` bytes."""
    if compression == "":
        return data[:size]
    if compression == "lz4":
        from lz4.frame import LZ4FrameDecompressor

        try:
            return bytes(LZ4FrameDecompressor().decompress(data, max_length=size))
        except Exception:  # a damaged block: nothing more to read from this chunk
            return b""
    if compression != "zstd":
        raise ValueError(f"chunk compression {compression!r} is not one MCAP defines")
    import zstandard

    out = bytearray()
    reader = zstandard.ZstdDecompressor().stream_reader(data)
    with contextlib.suppress(zstandard.ZstdError):  # a damaged tail: keep what came before it
        while len(out) < size:
            block = reader.read(min(1 << 20, size - len(out)))
            if not block:
                break
            out += block
    return bytes(out)


def chunk_records(content: bytes, whole: bool) -> Iterator[tuple[int, memoryview]]:
    """(opcode, content) of the complete schema, channel and message records of a chunk record,
    or (not `whole`) of the present head of a cut one. ValueError, saying what, where a complete
    chunk does not check out."""
    if len(content) < _CHUNK.size:
        raise ValueError("cut in the chunk header")
    _, _, size, crc, clen = _CHUNK.unpack_from(content)
    at = _CHUNK.size + clen
    if clen > len(content) - _CHUNK.size - 8 or size > MAX_CHUNK:
        raise ValueError("cut in the chunk header, or a size beyond any chunk")
    compression = content[_CHUNK.size : at].decode()
    (rlen,) = struct.unpack_from("<Q", content, at)
    present = content[at + 8 : at + 8 + min(rlen, len(content) - at - 8)]
    buf = _decompress(compression, present, size)
    if whole and len(present) != rlen:
        raise ValueError("its records run past the chunk's end")
    if whole and len(buf) != size:
        raise ValueError(f"does not decompress ({len(buf)} of {size} bytes)")
    if whole and crc and zlib.crc32(buf) != crc:
        raise ValueError("fails its CRC check")
    view, pos, n = memoryview(buf), 0, len(buf)
    while pos + RECORD.size <= n:
        op, length = RECORD.unpack_from(buf, pos)
        start = pos + RECORD.size
        if length > n - start:
            break
        if op in _KEPT:
            yield op, view[start : start + length]
        pos = start + length
    if whole and pos != n:
        raise ValueError("records do not parse")


def chunk_span(content: bytes) -> tuple[int, int]:
    """The log times of a chunk record's first and last message, from its header."""
    start, end = struct.unpack_from("<QQ", content)
    return start, end


def message_fields(body: bytes | memoryview) -> tuple[int, int, bytes | memoryview]:
    """(channel id, log time, data) of a message record's content."""
    if len(body) < _MESSAGE.size:
        raise ValueError("a message record shorter than its fields")
    channel_id, _, log_ns, _ = _MESSAGE.unpack_from(body)
    return channel_id, log_ns, body[_MESSAGE.size :]


def message_index_times(content: bytes) -> tuple[int, list[int]]:
    """(channel id, log times) a message index record's content lists; entries cut short are left out."""
    if len(content) < _INDEX.size:
        raise ValueError("a message index record shorter than its fields")
    channel_id, length = _INDEX.unpack_from(content)
    entries = content[_INDEX.size : _INDEX.size + length]
    usable = len(entries) - len(entries) % _INDEX_ENTRY.size
    return channel_id, sorted(t for t, _ in _INDEX_ENTRY.iter_unpack(entries[:usable]))
