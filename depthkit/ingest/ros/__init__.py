"""Ingesting librealsense recorder and realsense-ros driver recordings (ROS1/ROS2 bags, MCAP)."""

from depthkit.ingest.ros.batch import ingest_many, results_table
from depthkit.ingest.ros.ingest import IngestOptions, IngestResult, ingest_recording, parse_intrinsics
from depthkit.ingest.ros.reader import Recording, TopicInfo, open_recording
from depthkit.ingest.ros.topics import Streams, find_streams

__all__ = [
    "IngestOptions",
    "IngestResult",
    "Recording",
    "Streams",
    "TopicInfo",
    "find_streams",
    "ingest_many",
    "ingest_recording",
    "open_recording",
    "parse_intrinsics",
    "results_table",
]
