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
"""

from __future__ import annotations

import contextlib
import heapq
import os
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
from depthkit.ingest.ros.stream import (
    HEAD_BYTES,
    CorruptRecordingError,
    Recording,
    TopicInfo,
    tolerant_deserialize,
)

__all__ = [
    "CorruptRecordingError",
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


def _uncompressed(reader: Reader1, conns: Sequence[Connection]) -> bool:
    none = ros1_decompressors[Compression.NONE.value]
    return all(reader.chunks[e.chunk_pos].decompressor is none for c in conns for e in reader.indexes[c.id])


def _ros1_heads(reader: Reader1, conns: Sequence[Connection], size: int) -> Iterator[tuple[str, int, bytes]]:
    """The first `size` bytes of each message of `conns` in an indexed ROS1 bag with
    uncompressed chunks, in the order rosbags yields them, read in place: the planning pass
    reads a few bytes of each message instead of the whole recording."""
    assert reader.bio is not None
    bio, topic_of = reader.bio, {c.id: c.topic for c in conns}
    for entry in heapq.merge(*(reader.indexes[c.id] for c in conns)):
        bio.seek(reader.chunks[entry.chunk_pos].datapos + entry.offset)
        while (header := Header.read(bio)).get_uint8("op") == RecordType.CONNECTION:
            bio.seek(read_uint32(bio), os.SEEK_CUR)
        if header.get_uint8("op") != RecordType.MSGDATA:
            raise ValueError("expected a message data record at an index entry")
        length = read_uint32(bio)
        yield topic_of[header.get_uint32("conn")], entry.time, bio.read(min(length, size))


class _RosbagsRecording(Recording):
    def __init__(self, path: Path, parts: list[Path]) -> None:
        self.path = path
        ros2_storage = path.is_dir() or path.suffix == ".db3"
        self.recovered = ros2_storage and not ((path if path.is_dir() else path.parent) / "metadata.yaml").exists()
        self._readers: list[AnyReader] = []
        try:
            for part in parts:
                reader = AnyReader([part], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
                reader.open()
                self._readers.append(reader)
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
                if size is not None and isinstance(bag, Reader1) and _uncompressed(bag, conns):
                    yield from _ros1_heads(bag, conns, size)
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
        except Exception as exc:  # mcap raises its own record errors, struct and zstd errors
            self._file.close()
            raise self._corrupt(exc) from None
        self._store = store

    def messages(self, topics: Collection[str]) -> Iterator[tuple[str, int, bytes | memoryview]]:
        try:
            for _, channel, message in self._reader.iter_messages(topics=list(topics), log_time_order=True):
                yield channel.topic, message.log_time, message.data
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
