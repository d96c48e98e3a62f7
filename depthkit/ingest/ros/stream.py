"""The interface every ROS reader gives: an open recording as one stream of (topic, time, bytes).

Kept apart from the readers (`depthkit.ingest.ros.reader` for whole containers,
`depthkit.ingest.ros.recover` for containers cut short) so that both build on it.
"""

from __future__ import annotations

import re
from collections.abc import Collection, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

from rosbags.typesys.store import Typestore

from depthkit.ingest.errors import IngestError

__all__ = [
    "HEAD_BYTES",
    "CorruptRecordingError",
    "DamagedChunk",
    "Recording",
    "Serialization",
    "TopicInfo",
    "short_reason",
    "tolerant_deserialize",
]

Serialization = Literal["ros1", "cdr"]
HEAD_BYTES = 64  # a std_msgs/Header's seq and stamp, with room for a CDR encapsulation


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    msgtype: str  # rosbags style: "sensor_msgs/msg/Image"
    count: int


@dataclass(frozen=True)
class DamagedChunk:
    """A stretch of a recording that cannot be read (a chunk that does not decompress or parse)."""

    start_ns: int  # the log times its index gives for its first and last message
    end_ns: int
    held: dict[str, int]  # topic -> messages the chunk held
    lost: dict[str, list[int]] = field(default_factory=dict)  # topic -> log times of those messages
    why: str = ""
    recording_start_ns: int = 0  # the recording's first log time, for `span`

    def span(self) -> str:
        """Where it lies, in seconds into the recording: ``"1.200-1.466 s"``."""
        t0 = self.recording_start_ns
        return f"{(self.start_ns - t0) / 1e9:.3f}-{(self.end_ns - t0) / 1e9:.3f} s"

    def what(self) -> str:
        """What it held: ``"3 messages: /camera/color/image_raw"``."""
        n = sum(self.held.values())
        return f"{n} message{'s' * (n != 1)}: {', '.join(sorted(self.held))}"


def short_reason(exc: BaseException) -> str:
    """An exception as one short phrase: its message's first line, without tuple quoting."""
    text = str(exc).strip()
    # rosbags words some errors as "...: ('reason',)", the repr of an exception's args
    text = re.sub(r"""\((['"])(.*?)\1,?\)""", r"\2", text)
    return text.splitlines()[0].rstrip(".") if text else type(exc).__name__


class CorruptRecordingError(IngestError):
    """The recording's container cannot be read as a whole (truncated, no index or summary)."""


class Recording:
    """An open recording: its topics, its messages in time order, and a tolerant deserializer."""

    path: Path
    serialization: Serialization
    topics: dict[str, TopicInfo]
    recovered: bool = False  # read without its index, summary or metadata.yaml
    damaged: Sequence[DamagedChunk] = ()  # stretches left out so far (by readers that can skip one)

    def messages(self, topics: Collection[str]) -> Iterator[tuple[str, int, bytes | memoryview]]:
        raise NotImplementedError

    def heads(self, topics: Collection[str], size: int = HEAD_BYTES) -> Iterator[tuple[str, int, bytes | memoryview]]:
        """Like `messages`, with the first `size` bytes of each message: enough for its header
        stamp, which is all the planning pass needs. Readers that can seek to a message read
        no more than that; this default reads each whole message."""
        for topic, log_ns, raw in self.messages(topics):
            yield topic, log_ns, raw[:size]

    def deserialize(self, raw: bytes | memoryview, msgtype: str) -> Any:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Recording:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _corrupt(self, exc: BaseException) -> IngestError:
        return CorruptRecordingError(f"{self.path}: unreadable or corrupt recording ({short_reason(exc)})")


def tolerant_deserialize(store: Typestore, raw: bytes | memoryview, msgtype: str, serialization: Serialization) -> Any:
    """Deserialize, ignoring bytes a writer appended after the defined fields."""
    if serialization == "ros1":
        msgdef = store.get_msgdef(msgtype)
        message, _ = msgdef.deserialize_ros1(raw, 0, msgdef.cls, store)
        return message
    return store.deserialize_cdr(raw, msgtype)
