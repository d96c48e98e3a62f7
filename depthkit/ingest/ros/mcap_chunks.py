"""An indexed MCAP file read chunk by chunk, a damaged chunk left out.

The MCAP libraries read a chunk and raise on the first one that does not decompress or
fails its CRC, which ends the whole recording there. A depth recording's chunks are
independent stretches of it: here each chunk the summary indexes is read and checked on its
own (`depthkit.ingest.ros.mcap_records.chunk_records`); one that does not check out is left
out and noted as a `DamagedChunk`, with the log times of the messages it held taken from its
message index records (which sit after it in the file and are read only then), and the rest
of the recording is read. Both profiles go through here: ROS1 (``ros1msg``) and ROS2 (CDR).

Every offset and length the summary gives is checked against the file's size before it is
read, so a hostile index allocates nothing. Messages come in log-time order: chunks are
taken by their first message's time and their messages merged, as the libraries do.
"""

from __future__ import annotations

import heapq
import struct
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import Any, BinaryIO

from depthkit.ingest.ros import mcap_records as mc
from depthkit.ingest.ros.stream import DamagedChunk, short_reason

__all__ = ["McapChunks"]

Message = tuple[str, int, bytes | memoryview]  # topic, log time (ns), data


class McapChunks:
    """The chunks an MCAP file's summary indexes, each checked once on first use."""

    def __init__(self, file: BinaryIO, summary: Any, damaged: list[DamagedChunk]) -> None:
        self.file = file
        self.size = file.seek(0, 2)
        self.damaged = damaged
        self.topic_of: dict[int, str] = {cid: ch.topic for cid, ch in summary.channels.items()}
        self.chunks = sorted(summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset))
        stats = summary.statistics
        self.start_ns = int(stats.message_start_time) if stats else min(c.message_start_time for c in self.chunks)
        self.bad: set[int] = set()  # chunk offsets found damaged: noted once, skipped on every later pass

    def read(self, topics: Collection[str], size: int | None = None) -> Iterator[Message]:
        """Messages on `topics` in log-time order, whole or (`size`) their first bytes."""
        wanted = {cid for cid, topic in self.topic_of.items() if topic in topics}
        pending: list[tuple[int, int, Message]] = []  # (log time, arrival, message): a merge of overlapping chunks
        arrival = 0
        for chunk in self.chunks:
            if chunk.message_index_offsets and not wanted & chunk.message_index_offsets.keys():
                continue
            while pending and pending[0][0] < chunk.message_start_time:
                yield heapq.heappop(pending)[2]
            for log_ns, message in self._messages(chunk, wanted, size):
                heapq.heappush(pending, (log_ns, arrival, message))
                arrival += 1
        while pending:
            yield heapq.heappop(pending)[2]

    def _messages(self, chunk: Any, wanted: set[int], size: int | None) -> list[tuple[int, Message]]:
        """The wanted messages of one chunk, or none where it is damaged (noted the first time)."""
        if chunk.chunk_start_offset in self.bad:
            return []
        try:
            content = self._chunk_content(chunk)
            out: list[tuple[int, Message]] = []
            for op, body in mc.chunk_records(content, True):
                if op != mc.OP_MESSAGE:
                    continue
                channel, log_ns, data = mc.message_fields(body)
                if channel in wanted:
                    out.append((log_ns, (self.topic_of[channel], log_ns, data if size is None else data[:size])))
            return out
        except Exception as exc:  # struct, zstd, lz4 and our own ValueErrors on damaged bytes
            self._note(chunk, short_reason(exc))
            return []

    def _chunk_content(self, chunk: Any) -> bytes:
        """The chunk record the index points at, its length checked against the file first."""
        at, length = chunk.chunk_start_offset, chunk.chunk_length
        if at < 0 or length < mc.RECORD.size or at + length > self.size:
            raise ValueError(f"the index points past the file's end ({at}+{length} > {self.size} bytes)")
        self.file.seek(at)
        op, content_length = mc.RECORD.unpack(self.file.read(mc.RECORD.size))
        if op != mc.OP_CHUNK or content_length != length - mc.RECORD.size:
            raise ValueError("the index points at no chunk record")
        return self.file.read(content_length)

    def _note(self, chunk: Any, why: str) -> None:
        self.bad.add(chunk.chunk_start_offset)
        offsets = chunk.message_index_offsets.items()
        lost = {self.topic_of.get(cid, str(cid)): self._index_times(at) for cid, at in offsets}
        held = {topic: len(times) for topic, times in lost.items()}
        self.damaged.append(
            DamagedChunk(chunk.message_start_time, chunk.message_end_time, held, lost, why, self.start_ns)
        )

    def _index_times(self, at: int) -> list[int]:
        """The log times a message index record lists; none where it cannot be read either."""
        try:
            if at < 0 or at + mc.RECORD.size > self.size:
                return []
            self.file.seek(at)
            op, length = mc.RECORD.unpack(self.file.read(mc.RECORD.size))
            if op != mc.OP_MESSAGE_INDEX or length > self.size - at - mc.RECORD.size:
                return []
            return mc.message_index_times(self.file.read(length))[1]
        except (OSError, ValueError, struct.error):
            return []


def open_chunks(path: Path, file: BinaryIO, damaged: list[DamagedChunk]) -> McapChunks | None:
    """`McapChunks` over an MCAP file whose summary indexes its chunks; None for an unchunked
    file (messages at the top level, which the libraries read record by record)."""
    from mcap.reader import make_reader

    summary = make_reader(file).get_summary()
    if summary is None:
        raise ValueError(f"{path}: no summary section (the file may be truncated)")
    return McapChunks(file, summary, damaged) if summary.chunk_indexes else None
