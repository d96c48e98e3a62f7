"""Opening any ROS recording as one stream of (topic, time, bytes).

- ROS1 ``.bag`` files, ROS2 folders (``metadata.yaml`` + ``.db3``/``.mcap``) and bare ROS2
  ``.mcap`` files: through rosbags, whose reader registers custom types (``realsense_msgs/*``)
  from the recording's own definitions. A ROS2 folder (or a ``.db3`` in one) without
  ``metadata.yaml`` was never closed by its recorder (a power loss): it is refused unless
  ``--recover`` is given, and then read from its storage files and marked recovered.
- ``.mcap`` files of the ROS1 profile (``ros1msg`` schemas): through the ``mcap`` library,
  with their types registered in a ROS1 typestore.

Whatever the underlying library raises on a truncated or corrupt file is reported as one
`IngestError` naming the file; for a container cut short (no index, summary or footer) the
message names ``--recover``, which reads it record by record (`depthkit.ingest.ros.recover`).
A file that is no recording at all (empty, or another format under a recording's suffix) is
said to be so, with what it starts with.

An indexed ROS1 bag, and a chunked MCAP file of either profile (`depthkit.ingest.ros.mcap_chunks`),
are read chunk by chunk: a chunk that does not decompress or whose records do not parse is a
damaged stretch of the recording. Its messages are left out and the chunk is noted in
`Recording.damaged` (its time span and what it held); the rest is read.
"""

from __future__ import annotations

import contextlib
import heapq
import io
import os
import struct
from collections.abc import Collection, Iterator, Sequence
from pathlib import Path
from typing import Any, BinaryIO

from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection
from rosbags.rosbag1 import Reader as Reader1
from rosbags.rosbag1.reader import Compression, Header, RecordType, read_uint32
from rosbags.rosbag1.reader import decompressors as ros1_decompressors
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from depthkit.ingest.errors import IngestError
from depthkit.ingest.ros import mcap_records as mc
from depthkit.ingest.ros.mcap_chunks import McapChunks, open_chunks
from depthkit.ingest.ros.stream import (
    HEAD_BYTES,
    CorruptRecordingError,
    DamagedChunk,
    Recording,
    TopicInfo,
    short_reason,
    tolerant_deserialize,
)

__all__ = [
    "CorruptRecordingError",
    "DamagedChunk",
    "Recording",
    "TopicInfo",
    "open_recording",
    "recording_paths",
    "tolerant_deserialize",
]

_STORAGE_SUFFIXES = (".db3", ".mcap")


def _normalize_type(name: str) -> str:
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


def _mcap_profile(path: Path) -> str:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        if header.profile:
            return header.profile
        summary = reader.get_summary()
        if summary is not None:
            for schema in summary.schemas.values():
                return "ros1" if schema.encoding == "ros1msg" else "ros2"
    return ""


def recording_paths(path: Path) -> list[Path]:
    """The recordings a command-line path names: itself, or each ``.bag`` in a plain folder."""
    if path.is_dir() and not (path / "metadata.yaml").exists() and not _storage_files(path):
        bags = sorted(path.glob("*.bag"))
        if bags:
            return bags
    return [path]


def _storage_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix in _STORAGE_SUFFIXES and p.is_file())


_U32 = struct.Struct("<I")
_NONE = ros1_decompressors[Compression.NONE.value]


def _check_chunk(src: BinaryIO, end: int) -> None:
    """Walk a chunk's records from `src`'s position to `end`: ValueError where one does not
    parse (a length past the chunk, a header that is not name=value fields, another record
    type than connection or message data)."""
    pos = src.tell()
    while pos < end:
        head = src.read(4)
        if len(head) < 4 or _U32.unpack(head)[0] > end - pos - 8:
            raise ValueError("a record header runs past the chunk's end")
        src.seek(pos)
        header = Header.read(src)
        op = header.get_uint8("op")
        if op not in (RecordType.MSGDATA, RecordType.CONNECTION):
            raise ValueError(f"record type {op} inside a chunk")
        pos = src.tell() + 4 + read_uint32(src)
        if pos > end:
            raise ValueError("a record runs past the chunk's end")
        src.seek(pos)


class _Ros1Chunks:
    """An indexed ROS1 bag read chunk by chunk: each chunk checked once, a damaged one left out."""

    def __init__(self, reader: Reader1, damaged: list[DamagedChunk]) -> None:
        self.reader = reader
        self.damaged = damaged
        self.checked: dict[int, bool] = {}  # chunk position -> readable
        self.topic_of = {c.id: c.topic for c in reader.connections}
        self.info = {ci.pos: ci for ci in reader.chunk_infos}

    def _readable(self, pos: int, buf: io.BytesIO | None) -> bool:
        """Check chunk `pos` (decompressed in `buf`, or in place in the file) on first use."""
        if pos in self.checked:
            return self.checked[pos]
        chunk = self.reader.chunks[pos]
        src: BinaryIO
        if buf is None:
            assert self.reader.bio is not None
            src, end = self.reader.bio, chunk.datapos + chunk.datasize
            src.seek(chunk.datapos)
        else:
            src, end = buf, len(buf.getbuffer())
            src.seek(0)
        try:
            _check_chunk(src, end)
        except Exception as exc:  # rosbags' ReaderError, struct errors, ValueError
            self._note(pos, f"records do not parse ({short_reason(exc)})")
        else:
            self.checked[pos] = True
        return self.checked[pos]

    def _note(self, pos: int, why: str) -> None:
        self.checked[pos] = False
        info = self.info[pos]
        held = {self.topic_of.get(cid, str(cid)): n for cid, n in info.connection_counts.items()}
        lost = {
            self.topic_of[cid]: [e.time for e in self.reader.indexes[cid] if e.chunk_pos == pos]
            for cid in info.connection_counts
            if cid in self.topic_of
        }
        self.damaged.append(DamagedChunk(info.start_time, info.end_time, held, lost, why, self.reader.start_time))

    def read(self, conns: Sequence[Connection], size: int | None) -> Iterator[tuple[str, int, bytes]]:
        """Messages of `conns` in time order, whole or (`size`) their first bytes. Uncompressed
        chunks are read in place, a few bytes per message where only heads are asked for."""
        reader, bio = self.reader, self.reader.bio
        assert bio is not None
        wanted = {c.id for c in conns}
        current: tuple[int, io.BytesIO | None] = (-1, None)
        for entry in heapq.merge(*(reader.indexes[c.id] for c in conns)):
            pos = entry.chunk_pos
            if self.checked.get(pos) is False:
                continue
            chunk = reader.chunks[pos]
            if chunk.decompressor is _NONE:
                src: BinaryIO = bio
                if not self._readable(pos, None):
                    continue
                src.seek(chunk.datapos + entry.offset)
            else:
                if current[0] != pos:
                    try:
                        bio.seek(chunk.datapos)
                        current = (pos, io.BytesIO(chunk.decompressor(bio.read(chunk.datasize))))
                    except Exception as exc:  # lz4 and bz2 raise their own errors on damaged data
                        self._note(pos, f"does not decompress ({short_reason(exc)})")
                        continue
                buf = current[1]
                assert buf is not None
                if not self._readable(pos, buf):
                    continue
                src = buf
                src.seek(entry.offset)
            while (header := Header.read(src)).get_uint8("op") == RecordType.CONNECTION:
                src.seek(read_uint32(src), os.SEEK_CUR)
            conn = header.get_uint32("conn") if header.get_uint8("op") == RecordType.MSGDATA else -1
            if conn not in wanted:
                raise ValueError("the index points at another record than its message")
            length = read_uint32(src)
            yield self.topic_of[conn], entry.time, src.read(length if size is None else min(length, size))


class _RosbagsRecording(Recording):
    def __init__(self, path: Path, parts: list[Path]) -> None:
        self.path = path
        ros2_storage = path.is_dir() or path.suffix == ".db3"
        self.recovered = ros2_storage and not ((path if path.is_dir() else path.parent) / "metadata.yaml").exists()
        self._readers: list[AnyReader] = []
        self._chunks: dict[int, _Ros1Chunks] = {}
        self._mcap: dict[int, list[McapChunks]] = {}  # reader -> its chunked .mcap storage files
        self._files: list[BinaryIO] = []
        self._damaged: list[DamagedChunk] = []
        self.damaged = self._damaged
        try:
            for part in parts:
                reader = AnyReader([part], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
                reader.open()
                self._readers.append(reader)
                self._mcap[id(reader)] = self._mcap_chunks(reader)
        except Exception as exc:  # rosbags, sqlite3, lz4, zstd and struct all raise their own types
            self.close()
            raise self._corrupt(exc) from None
        self.serialization = "cdr" if self._readers[0].is2 else "ros1"
        counts: dict[str, TopicInfo] = {}
        for reader in self._readers:
            for c in reader.connections:
                old = counts.get(c.topic)
                counts[c.topic] = TopicInfo(c.topic, c.msgtype, c.msgcount + (old.count if old else 0))
        self.topics = counts

    def _mcap_chunks(self, reader: AnyReader) -> list[McapChunks]:
        """Chunk-by-chunk readers of a ROS2 bag's .mcap storage files; none where one is unchunked."""
        bag = reader.readers[0] if len(reader.readers) == 1 else None
        storage = getattr(bag, "storage", None)  # a folder's reader holds its files' readers
        storages = getattr(storage, "storages", None) or ([storage] if storage is not None else [])
        paths = [Path(s.path) for s in storages if Path(str(getattr(s, "path", ""))).suffix == ".mcap"]
        if not paths or len(paths) != len(storages):
            return []
        chunked = []
        for path in paths:
            f = open(path, "rb")  # noqa: SIM115 (closed in close())
            self._files.append(f)
            chunks = open_chunks(path, f, self._damaged)
            if chunks is None:
                return []
            chunked.append(chunks)
        return chunked

    def messages(self, topics: Collection[str]) -> Iterator[tuple[str, int, bytes | memoryview]]:
        return self._read(topics, None)

    def heads(self, topics: Collection[str], size: int = HEAD_BYTES) -> Iterator[tuple[str, int, bytes | memoryview]]:
        return self._read(topics, size)

    def _read(self, topics: Collection[str], size: int | None) -> Iterator[tuple[str, int, bytes | memoryview]]:
        """Whole messages, or (`size`) their first bytes, read in place where the bag allows."""
        wanted = set(topics)
        try:
            for reader in self._readers:
                conns = [c for c in reader.connections if c.topic in wanted]
                if not conns:
                    continue
                bag = reader.readers[0] if len(reader.readers) == 1 else None
                if isinstance(bag, Reader1):
                    if id(bag) not in self._chunks:
                        self._chunks[id(bag)] = _Ros1Chunks(bag, self._damaged)
                    yield from self._chunks[id(bag)].read(conns, size)
                    continue
                if mcaps := self._mcap[id(reader)]:
                    yield from heapq.merge(*(m.read(wanted, size) for m in mcaps), key=lambda m: m[1])
                    continue
                for conn, t, raw in reader.messages(connections=conns):
                    yield conn.topic, t, raw if size is None else raw[:size]
        except IngestError:
            raise
        except Exception as exc:  # a corrupt chunk surfaces as whatever its decoder raises
            raise self._corrupt(exc) from None

    def deserialize(self, raw: bytes | memoryview, msgtype: str) -> Any:
        try:
            return tolerant_deserialize(self._readers[0].typestore, raw, msgtype, self.serialization)
        except Exception as exc:
            raise IngestError(f"{self.path}: cannot deserialize a {msgtype} message ({exc})") from None

    def close(self) -> None:
        for reader in self._readers:
            with contextlib.suppress(Exception):  # closing a half-opened reader must not hide the first error
                reader.close()
        self._readers = []
        for f in self._files:
            f.close()
        self._files = []


class _McapRos1Recording(Recording):
    def __init__(self, path: Path) -> None:
        from mcap.reader import make_reader

        self.path = path
        self.serialization = "ros1"
        self._file: BinaryIO = open(path, "rb")  # noqa: SIM115 (open for the recording's lifetime)
        try:
            self._reader = make_reader(self._file)
            summary = self._reader.get_summary()
            if summary is None:
                raise ValueError("no summary section (the file may be truncated)")
            store = get_typestore(Stores.ROS1_NOETIC)
            types: dict[int, str] = {}
            for sid, schema in summary.schemas.items():
                name = _normalize_type(schema.name)
                types[sid] = name
                if schema.encoding == "ros1msg" and schema.data:
                    store.register(get_types_from_msg(schema.data.decode(), name))
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            self.topics = {
                ch.topic: TopicInfo(ch.topic, types.get(ch.schema_id, ""), int(counts.get(cid, 0)))
                for cid, ch in summary.channels.items()
            }
            self.damaged: list[DamagedChunk] = []
            self._chunks = McapChunks(self._file, summary, self.damaged) if summary.chunk_indexes else None
        except Exception as exc:  # mcap raises its own record errors, struct and zstd errors
            self._file.close()
            raise self._corrupt(exc) from None
        self._store = store

    def messages(self, topics: Collection[str]) -> Iterator[tuple[str, int, bytes | memoryview]]:
        return self.heads(topics, None)

    def heads(
        self, topics: Collection[str], size: int | None = HEAD_BYTES
    ) -> Iterator[tuple[str, int, bytes | memoryview]]:
        if self._chunks is not None:
            yield from self._chunks.read(topics, size)
            return
        try:
            for _, channel, message in self._reader.iter_messages(topics=list(topics), log_time_order=True):
                yield channel.topic, message.log_time, message.data if size is None else message.data[:size]
        except Exception as exc:  # as above
            raise self._corrupt(exc) from None

    def deserialize(self, raw: bytes | memoryview, msgtype: str) -> Any:
        try:
            return tolerant_deserialize(self._store, raw, msgtype, "ros1")
        except Exception as exc:
            raise IngestError(f"{self.path}: cannot deserialize a {msgtype} message ({exc})") from None

    def close(self) -> None:
        self._file.close()


def open_recording(path: str | Path, *, recover: bool = False) -> Recording:
    """Open a ROS1 bag, ROS2 bag (folder or storage file) or ROS1/ROS2-profile MCAP file.

    A container that cannot be read whole (no index, summary or footer) is read record by
    record with `recover` (`depthkit.ingest.ros.recover`); without it the error names the flag.
    """
    p = Path(path)
    if not p.exists():
        raise IngestError(f"{p}: no such file or folder")
    if p.is_file():
        _check_signature(p)
    try:
        return _open(p, recover)
    except CorruptRecordingError as exc:
        parts = _recoverable(p)
        if not parts:
            raise
        if not recover:
            raise CorruptRecordingError(f"{exc}; if it was cut short, --recover reads what it holds") from None
    from depthkit.ingest.ros.recover import McapRecovered, Ros1Recovered

    if parts[0].suffix == ".bag":
        return Ros1Recovered(p)
    return McapRecovered(p, parts)


_RECORDING_MAGIC = {".bag": (b"#ROSBAG V",), ".mcap": (mc.MAGIC,), ".db3": (b"SQLite format 3\0",)}
_OTHER_FORMATS = (
    (b"\x89PNG\r\n\x1a\n", "a PNG signature"),
    (b"\xff\xd8\xff", "a JPEG signature"),
    (b"\x89HDF\r\n\x1a\n", "an HDF5 signature"),
    (b"PK\x03\x04", "a ZIP signature"),
    (b"\x1f\x8b", "a gzip signature"),
    (b"BZh", "a bzip2 signature"),
    (b"\x28\xb5\x2f\xfd", "a zstd signature"),
    (b"\x04\x22\x4d\x18", "an lz4 signature"),
    (b"%PDF", "a PDF signature"),
    (b"SQLite format 3\0", "an SQLite signature (a ROS2 .db3?)"),
    (mc.MAGIC, "an MCAP signature (a .mcap?)"),
    (b"#ROSBAG V", "a ROS1 bag signature (a .bag?)"),
)


def _check_signature(p: Path) -> None:
    """A file that is empty, or is not the container its suffix names, is said to be so at once
    (rather than as a reader's decoding error, or a hint at ``--recover`` that cannot help)."""
    try:
        with open(p, "rb") as f:
            head = f.read(16)
    except OSError as exc:
        raise IngestError(f"{p}: cannot read ({exc.strerror or exc})") from None
    if not head:
        raise IngestError(f"{p}: empty file")
    magic = _RECORDING_MAGIC.get(p.suffix)
    if magic is None or any(head.startswith(m[: len(head)]) for m in magic):
        return
    what = next((name for sig, name in _OTHER_FORMATS if head.startswith(sig)), None)
    if what is None:
        text = all(32 <= b < 127 or b in b"\t\r\n" for b in head)
        what = "text" if text else "bytes " + head[:8].hex(" ")
    raise IngestError(f"{p}: not a ROS bag, MCAP or realsense-viewer recording (starts with {what})")


def _recoverable(p: Path) -> list[Path]:
    """The files `--recover` would walk: a .bag, a .mcap, or a folder's .mcap storage files."""
    if p.is_file():
        return [p] if p.suffix in (".bag", ".mcap") else []
    parts = _storage_files(p)
    return parts if parts and all(x.suffix == ".mcap" for x in parts) else []


def _unclosed(p: Path, parts: list[Path], recover: bool) -> None:
    """Refuse a ROS2 bag its recorder never closed (no metadata.yaml) unless `recover` is given."""
    if not recover:
        kinds = "/".join(sorted({x.suffix for x in parts}))
        raise IngestError(
            f"{p}: ROS2 bag without metadata.yaml (its recorder never closed it, e.g. a power loss); "
            f"--recover reads its {kinds} storage file(s)"
        )


def _open(p: Path, recover: bool) -> Recording:
    if p.is_dir():
        if (p / "metadata.yaml").exists():
            return _RosbagsRecording(p, [p])
        parts = _storage_files(p)
        if not parts:
            raise IngestError(f"{p}: folder holds no metadata.yaml, .db3, .mcap or .bag recording")
        if all(x.suffix == ".mcap" for x in parts) and _safe_profile(p, parts[0]) == "ros1":
            if len(parts) > 1:
                raise IngestError(f"{p}: several ROS1-profile .mcap files; give them one by one")
            return _McapRos1Recording(parts[0])
        _unclosed(p, parts, recover)
        return _RosbagsRecording(p, parts)
    if p.suffix == ".bag":
        return _RosbagsRecording(p, [p])
    if p.suffix == ".mcap":
        if _safe_profile(p, p) == "ros1":
            return _McapRos1Recording(p)
        return _RosbagsRecording(p, [p])
    if p.suffix == ".db3":
        if not (p.parent / "metadata.yaml").exists():
            _unclosed(p, [p], recover)
        return _RosbagsRecording(p, [p])
    raise IngestError(f"{p}: not a ROS recording (expected .bag, .db3, .mcap or a ROS2 bag folder)")


def _safe_profile(where: Path, path: Path) -> str:
    try:
        return _mcap_profile(path)
    except Exception as exc:  # any mcap/struct error: the file is not a readable MCAP
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CorruptRecordingError(f"{where}: unreadable or corrupt recording ({detail})") from None
