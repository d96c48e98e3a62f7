"""Reading what a recording cut short holds (``--recover``).

A recorder that loses power leaves a ROS1 ``.bag`` without its index (rosbags: "Bag is not
indexed"), or an ``.mcap`` without summary and footer. Both are still a stream of complete
records up to the cut:

- ROS1 bag format 2.0: after the ``#ROSBAG V2.0`` line, records of ``header_len, header
  (name=value fields), data_len, data``. Chunk records (op 0x05, compression ``none``, ``bz2``
  or ``lz4``) hold connection (0x07) and message-data (0x02) records; index records follow
  each chunk and the connection/chunk-info index ends the file. The walk keeps every message
  whose record is complete, the tail of a cut chunk included. A complete chunk that does not
  decompress or parse to its declared size is damaged: what it yields is kept, and it is
  noted in `Recording.damaged` with the time span and counts of the index records after it.
- MCAP: after the magic, records of ``opcode u8, length u64, content``, without the summary.
  Schema (0x03), channel (0x04) and message (0x05) records stand alone or sit in chunk
  records (0x06, compression ``""``, ``zstd`` or ``lz4``). The walk keeps every complete
  record, those in the present head of the chunk the cut falls in included (a recorder's
  chunk holds a second or more of depth); that chunk's CRC cannot match and is not checked.

Messages come in file order (recorders write them in arrival order). Every size read from
the file is checked against what is left of it before anything is allocated.
"""

from __future__ import annotations

import bz2
import contextlib
import io
import struct
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.msg import normalize_msgtype
from rosbags.typesys.store import Typestore

from depthkit.ingest.errors import IngestError
from depthkit.ingest.ros import mcap_records as mc
from depthkit.ingest.ros.stream import DamagedChunk, Recording, Serialization, TopicInfo, tolerant_deserialize

__all__ = ["McapRecovered", "Ros1Recovered"]

_MAGIC = b"#ROSBAG V2.0\n"
_U32 = struct.Struct("<I")
_MAX_HEADER = 64 << 20
_MAX_CHUNK = 1 << 32
_OP_MSG, _OP_INDEX, _OP_CHUNK, _OP_CONN = 2, 4, 5, 7
_INDEX_ENTRY = struct.Struct("<IIxxxx")  # sec, nsec (the offset into the chunk left out)


def _fields(header: bytes) -> dict[str, bytes] | None:
    """A record header's name=value fields, or None when it does not parse."""
    out: dict[str, bytes] = {}
    pos, n = 0, len(header)
    while pos < n:
        if pos + 4 > n:
            return None
        (size,) = _U32.unpack_from(header, pos)
        pos += 4
        if size > n - pos:
            return None
        name, eq, value = header[pos : pos + size].partition(b"=")
        if not eq:
            return None
        out[name.decode("latin-1")] = value
        pos += size
    return out


def _records(buf: bytes) -> Iterator[tuple[dict[str, bytes], int, int]]:
    """(header fields, data start, data end) of each complete record in `buf`."""
    pos, n = 0, len(buf)
    while pos + 4 <= n:
        (hlen,) = _U32.unpack_from(buf, pos)
        if hlen > n - pos - 8:
            return
        fields = _fields(buf[pos + 4 : pos + 4 + hlen])
        (dlen,) = _U32.unpack_from(buf, pos + 4 + hlen)
        start = pos + 8 + hlen
        if fields is None or dlen > n - start:
            return
        yield fields, start, start + dlen
        pos = start + dlen


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    """As much of a chunk as `data` (possibly cut short) holds, at most `size` bytes."""
    try:
        if compression == "none":
            return data[:size]
        if compression == "bz2":
            return bz2.BZ2Decompressor().decompress(data, max_length=size)
        if compression == "lz4":
            from lz4.frame import LZ4FrameDecompressor

            return bytes(LZ4FrameDecompressor().decompress(data, max_length=size))
    except Exception:  # a damaged tail: nothing more to read from this chunk
        return b""
    raise IngestError(f"chunk compression {compression!r} is not bag format 2.0 (none, bz2, lz4)")


def _mcap_top(f: BinaryIO, size: int) -> Iterator[tuple[int, bytes, bool]]:
    """(opcode, content, complete) of the schema, channel, message, chunk and message index
    records up to the footer or the cut; the last one is a cut chunk where the cut falls in a chunk."""
    if f.read(len(mc.MAGIC)) != mc.MAGIC:
        return
    pos = len(mc.MAGIC)
    while pos + mc.RECORD.size <= size:
        f.seek(pos)
        op, length = mc.RECORD.unpack(f.read(mc.RECORD.size))
        start = pos + mc.RECORD.size
        left = size - start
        if op == mc.OP_FOOTER:
            return
        if length > left:
            if op == mc.OP_CHUNK:
                yield op, f.read(min(left, mc.MAX_CHUNK)), False
            return
        if op in (mc.OP_SCHEMA, mc.OP_CHANNEL, mc.OP_MESSAGE, mc.OP_CHUNK, mc.OP_MESSAGE_INDEX):
            if length > mc.MAX_CHUNK:
                return
            yield op, f.read(length), True
        pos = start + length


@dataclass(frozen=True)
class _Chunk:
    data_pos: int
    data_len: int  # bytes present in the file (less than declared where the cut falls in it)
    compression: str
    size: int  # declared uncompressed size
    complete: bool = True  # all its bytes are in the file (the cut falls after it)


class _Base(Recording):
    recovered = True
    _store: Typestore

    def _register(self, text: str, msgtype: str, kind: str = "msg") -> None:
        try:
            types = get_types_from_idl(text) if kind == "idl" else get_types_from_msg(text, msgtype)
        except Exception:  # a definition rosbags cannot parse: its messages stay undeserializable
            return
        new = {name: d for name, d in types.items() if name not in self._store.fielddefs}
        try:
            self._store.register(new)
        except Exception:  # one conflicting definition: register the others, dependencies first
            for _ in range(2):
                for name, definition in new.items():
                    if name not in self._store.fielddefs:
                        with contextlib.suppress(Exception):
                            self._store.register({name: definition})

    def deserialize(self, raw: bytes | memoryview, msgtype: str) -> Any:
        try:
            return tolerant_deserialize(self._store, raw, msgtype, self.serialization)
        except Exception as exc:
            raise IngestError(f"{self.path}: cannot deserialize a {msgtype} message ({exc})") from None


class Ros1Recovered(_Base):
    """A ROS1 bag read by walking its records, without the index."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.serialization = "ros1"
        self._store = get_typestore(Stores.ROS1_NOETIC)
        self._file: BinaryIO = open(path, "rb")  # noqa: SIM115 (open for the recording's lifetime)
        self._size = path.stat().st_size
        self._conns: dict[int, tuple[str, str]] = {}  # conn id -> (topic, msgtype)
        self._top: list[tuple[int, int, dict[str, bytes]]] = []  # unchunked records: (data pos, len, fields)
        self._chunks: list[_Chunk] = []
        self._index: dict[int, dict[int, list[int]]] = {}  # chunk number -> conn id -> log times
        counts: dict[int, int] = {}
        bad: list[tuple[int, dict[int, int]]] = []  # damaged chunks: (number, messages read per conn)
        try:
            if self._file.read(len(_MAGIC)) != _MAGIC:
                raise IngestError(f"{path}: not a ROS1 bag of format 2.0 (no #ROSBAG V2.0 line)")
            self._scan()
            for k, chunk in enumerate(self._chunks):
                parsed, read = 0, dict[int, int]()  # where the last complete record ends; messages per conn
                for fields, _, stop in self._chunk_records(chunk):
                    self._note(fields, counts)
                    self._note(fields, read)
                    parsed = stop
                if chunk.complete and parsed != chunk.size:
                    bad.append((k, read))
            for _, _, fields in self._top:
                self._note(fields, counts)
            if not self._conns:
                raise IngestError(f"{path}: no complete connection record before the cut; nothing to recover")
        except BaseException:
            self._file.close()
            raise
        self.topics = {}
        for cid, (topic, msgtype) in self._conns.items():
            old = self.topics.get(topic)
            self.topics[topic] = TopicInfo(topic, msgtype, counts.get(cid, 0) + (old.count if old else 0))
        self.damaged = [self._damaged(k, read) for k, read in bad]

    def _damaged(self, k: int, read: dict[int, int]) -> DamagedChunk:
        """Chunk `k`, which did not decompress or parse whole: its span and counts from its index records."""
        index = self._index.get(k, {})
        times = sorted(t for ts in index.values() for t in ts)
        starts = [min(ts) for c in self._index.values() for ts in c.values() if ts]
        t0 = min(starts) if starts else 0
        topic = {cid: self._conns.get(cid, (f"connection {cid}", ""))[0] for cid in index}
        held = {topic[cid]: len(ts) for cid, ts in index.items()}
        lost = {topic[cid]: sorted(ts)[read.get(cid, 0) :] for cid, ts in index.items()}
        span = (times[0], times[-1]) if times else (t0, t0)
        return DamagedChunk(*span, held, lost, "does not decompress or parse to its declared size", t0)

    def _scan(self) -> None:
        """Top-level records up to the end of the file or the first incomplete one."""
        f, pos = self._file, len(_MAGIC)
        while pos + 4 <= self._size:
            f.seek(pos)
            (hlen,) = _U32.unpack(f.read(4))
            if hlen > min(_MAX_HEADER, self._size - pos - 8):
                return
            fields = _fields(f.read(hlen))
            (dlen,) = _U32.unpack(f.read(4))
            start = pos + 8 + hlen
            if fields is None or len(fields.get("op", b"")) != 1:
                return
            op = fields["op"][0]
            present = min(dlen, self._size - start)
            if op == _OP_CHUNK:
                size = _U32.unpack(fields.get("size", b"\0\0\0\0")[:4])[0]
                compression = fields.get("compression", b"none").decode("latin-1")
                if size > _MAX_CHUNK:
                    return
                self._chunks.append(_Chunk(start, present, compression, size, present == dlen))
            elif op == _OP_INDEX and present == dlen and self._chunks and len(fields.get("conn", b"")) >= 4:
                f.seek(start)
                entries = f.read(dlen)
                times = [s * 1_000_000_000 + ns for s, ns in _INDEX_ENTRY.iter_unpack(entries[: dlen - dlen % 12])]
                conn = _U32.unpack(fields["conn"][:4])[0]
                self._index.setdefault(len(self._chunks) - 1, {}).setdefault(conn, []).extend(times)
            elif op == _OP_CONN and present == dlen:
                f.seek(start)
                self._connection(fields, f.read(dlen))
            elif op == _OP_MSG and present == dlen:
                self._top.append((start, dlen, fields))
            if present < dlen:
                return
            pos = start + dlen

    def _connection(self, fields: dict[str, bytes], data: bytes) -> None:
        cid = _U32.unpack(fields["conn"][:4])[0] if len(fields.get("conn", b"")) >= 4 else None
        info = _fields(data)
        if cid is None or info is None or cid in self._conns:
            return
        topic = (info.get("topic") or fields.get("topic") or b"").decode()
        msgtype = normalize_msgtype(info.get("type", b"").decode())
        self._register(info.get("message_definition", b"").decode(), msgtype)
        self._conns[cid] = (topic, msgtype)

    def _chunk_bytes(self, chunk: _Chunk) -> bytes:
        self._file.seek(chunk.data_pos)
        return _decompress(chunk.compression, self._file.read(chunk.data_len), chunk.size)

    def _chunk_records(self, chunk: _Chunk) -> Iterator[tuple[dict[str, bytes], int, int]]:
        buf = self._chunk_bytes(chunk)
        for fields, start, end in _records(buf):
            if fields.get("op", b"\0")[0] == _OP_CONN:
                self._connection(fields, buf[start:end])
            yield fields, start, end

    def _note(self, fields: dict[str, bytes], counts: dict[int, int]) -> None:
        if fields.get("op", b"\0")[0] == _OP_MSG and len(fields.get("conn", b"")) >= 4:
            cid = _U32.unpack(fields["conn"][:4])[0]
            counts[cid] = counts.get(cid, 0) + 1

    def _message(self, fields: dict[str, bytes], wanted: set[str]) -> tuple[str, int] | None:
        if fields.get("op", b"\0")[0] != _OP_MSG or len(fields.get("conn", b"")) < 4:
            return None
        conn = self._conns.get(_U32.unpack(fields["conn"][:4])[0])
        t = fields.get("time", b"")
        if conn is None or conn[0] not in wanted or len(t) < 8:
            return None
        sec, nsec = struct.unpack_from("<II", t)
        return conn[0], sec * 1_000_000_000 + nsec

    def messages(self, topics: Collection[str]) -> Iterator[tuple[str, int, bytes | memoryview]]:
        wanted = set(topics)
        for chunk in self._chunks:
            buf = self._chunk_bytes(chunk)
            view = memoryview(buf)
            for fields, start, end in _records(buf):
                found = self._message(fields, wanted)
                if found is not None:
                    yield found[0], found[1], view[start:end]
        for start, dlen, fields in self._top:
            found = self._message(fields, wanted)
            if found is not None:
                self._file.seek(start)
                yield found[0], found[1], self._file.read(dlen)

    def close(self) -> None:
        self._file.close()


class McapRecovered(_Base):
    """MCAP files (one, or the parts of a ROS2 folder) read record by record, without the summary."""

    def __init__(self, path: Path, parts: list[Path]) -> None:
        self.path = path
        self._parts = parts
        self._schemas: dict[tuple[int, int], tuple[str, str, bytes]] = {}  # (part, id) -> name, encoding, data
        self._channels: dict[tuple[int, int], tuple[str, str]] = {}  # (part, id) -> topic, msgtype
        counts: dict[tuple[int, int], int] = {}
        first_ns = 2**64
        for k, _, channel_id, log_ns, _ in self._walk(set()):
            counts[(k, channel_id)] = counts.get((k, channel_id), 0) + 1
            first_ns = min(first_ns, log_ns)
        self.damaged = self._damaged(min([first_ns, *(start for start, *_ in self._bad)]))
        self.serialization: Serialization = "ros1" if set(self._encodings) == {"ros1"} else "cdr"
        self._store = get_typestore(Stores.ROS1_NOETIC if self.serialization == "ros1" else Stores.ROS2_HUMBLE)
        for name, encoding, data in self._schemas.values():
            kind = "idl" if encoding == "ros2idl" else "msg"
            self._register(data.decode(errors="replace"), normalize_msgtype(name), kind)
        if not self._channels:
            raise IngestError(f"{path}: no complete channel record before the cut; nothing to recover")
        self.topics = {}
        for key, (topic, msgtype) in self._channels.items():
            old = self.topics.get(topic)
            self.topics[topic] = TopicInfo(topic, msgtype, counts.get(key, 0) + (old.count if old else 0))

    def _walk(self, wanted: set[str]) -> Iterator[tuple[int, str, int, int, bytes | memoryview]]:
        """(part, topic, channel id, log time, data) of messages on `wanted` (all: empty set) topics.
        A complete chunk that does not check out is left out, with the log times the message
        index records after it list (`_bad`), and the walk goes on; a damaged record ends the part."""
        self._encodings: list[str] = []
        self._bad: list[tuple[int, int, str, dict[str, list[int]]]] = []  # start, end, why, topic -> times
        self._after_bad = False  # the message index records just read follow a damaged chunk
        for k, part in enumerate(self._parts):
            with open(part, "rb") as f:
                try:
                    for op, content, whole in _mcap_top(f, part.stat().st_size):
                        if op == mc.OP_MESSAGE_INDEX:
                            self._lost(k, content)
                            continue
                        self._after_bad = False
                        if op != mc.OP_CHUNK:
                            found = self._record(k, op, memoryview(content), wanted)
                            if found is not None:
                                yield found
                            continue
                        try:
                            records = list(mc.chunk_records(content, whole))
                        except ValueError as exc:
                            if not whole:
                                raise
                            self._bad.append((*mc.chunk_span(content), str(exc), {}))
                            self._after_bad = True
                            continue
                        for inner, body in records:
                            found = self._record(k, inner, body, wanted)
                            if found is not None:
                                yield found
                except Exception:  # a damaged record, or the header of a cut chunk: the part ends there
                    continue

    def _lost(self, k: int, content: bytes) -> None:
        """A message index record right after a damaged chunk: the log times of what it held."""
        if not self._after_bad:
            return
        channel_id, times = mc.message_index_times(content)
        topic = self._channels.get((k, channel_id), (f"channel {channel_id}", ""))[0]
        self._bad[-1][3].setdefault(topic, []).extend(times)

    def _damaged(self, first_ns: int) -> list[DamagedChunk]:
        return [
            DamagedChunk(start, end, {t: len(ts) for t, ts in lost.items()}, lost, why, first_ns)
            for start, end, why, lost in self._bad
        ]

    def _record(
        self, k: int, op: int, body: memoryview, wanted: set[str]
    ) -> tuple[int, str, int, int, bytes | memoryview] | None:
        """Note a schema or channel record of part `k`; a message record's fields if it is wanted."""
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel, Schema

        if op == mc.OP_MESSAGE:
            channel_id, log_time, data = mc.message_fields(body)
            topic = self._channels.get((k, channel_id), ("", ""))[0]
            if wanted and topic not in wanted:
                return None
            return k, topic, channel_id, log_time, data
        stream = ReadDataStream(io.BytesIO(body))
        if op == mc.OP_SCHEMA:
            schema = Schema.read(stream)
            self._schemas[(k, schema.id)] = (schema.name, schema.encoding, bytes(schema.data))
        elif op == mc.OP_CHANNEL:
            channel = Channel.read(stream)
            known = self._schemas.get((k, channel.schema_id))
            self._channels[(k, channel.id)] = (channel.topic, normalize_msgtype(known[0]) if known else "")
            self._encodings.append(channel.message_encoding)
        return None

    def messages(self, topics: Collection[str]) -> Iterator[tuple[str, int, bytes | memoryview]]:
        wanted = set(topics)
        if not wanted:
            return
        for _, topic, _, log_time, data in self._walk(wanted):
            yield topic, log_time, data

    def close(self) -> None:
        return None
