"""NYU Depth v2 (labeled set) ingestion: ``depthkit ingest nyu``."""

from depthkit.ingest.nyu.ingest import NYU_INTRINSICS, NyuIngestResult, ingest_nyu, prepare_frame
from depthkit.ingest.nyu.mat import LabeledFile, read_splits

__all__ = [
    "NYU_INTRINSICS",
    "LabeledFile",
    "NyuIngestResult",
    "ingest_nyu",
    "prepare_frame",
    "read_splits",
]
