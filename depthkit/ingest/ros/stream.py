"""The interface every ROS reader gives: an open recording as one stream of (topic, time, bytes).

Kept apart from the readers (`depthkit.ingest.ros.reader` for whole containers,
`depthkit.ingest.ros.recover` for containers cut short) so that both build on it.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

from rosbags.typesys.store import Typestore

from depthkit.ingest.errors import IngestError

__all__ = ["HEAD_BYTES", "CorruptRecordingError", "Recording", "Serialization", "TopicInfo", "tolerant_deserialize"]

Serialization = Literal["ros1", "cdr"]
HEAD_BYTES = 64  # a std_msgs/Header's seq and stamp, with room for a CDR encapsulation


@dataclass(frozen=True)
class TopicInfo:
    topic: str
    msgtype: str  # rosbags style: "sensor_msgs/msg/Image"
    count: int


class CorruptRecordingError(IngestError):
    """The recording's container cannot be read as a whole (truncated, no index or summary)."""


class Recording:
    """An open recording: its topics, its messages in time order, and a tolerant deserializer."""

    path: Path
    serialization: Serialization
    topics: dict[str, TopicInfo]
    recovered: bool = False  # read without its index, summary or metadata.yaml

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
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return CorruptRecordingError(f"{self.path}: unreadable or corrupt recording ({detail})")


def tolerant_deserialize(store: Typestore, raw: bytes | memoryview, msgtype: str, serialization: Serialization) -> Any:
    """Deserialize, ignoring bytes a writer appended after the defined fields."""
    if serialization == "ros1":
        msgdef = store.get_msgdef(msgtype)
        message, _ = msgdef.deserialize_ros1(raw, 0, msgdef.cls, store)
        return message
    return store.deserialize_cdr(raw, msgtype)
