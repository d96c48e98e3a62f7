"""Thin-obstacle labels and the seVAE's loss weighting (``depthkit label``)."""

from depthkit.label.auto import DEFAULT_MAX_WIDTH_M, LabelReport, label_auto, propose, thin_candidates
from depthkit.label.coco import export_coco, frame_file_name, import_coco, parse_frame_file_name
from depthkit.label.errors import LabelError
from depthkit.label.rewrite import BlockRelabel, rewrite_labels
from depthkit.label.weights import (
    PROPOSED_LABEL,
    FrameWeigher,
    WeightConfig,
    is_proposal,
    shard_weights,
    thin_id_lists,
    thin_instance_ids,
    thin_rows,
    thin_weights,
)
from depthkit.label.width import measure_width_m, measure_width_px

__all__ = [
    "DEFAULT_MAX_WIDTH_M",
    "PROPOSED_LABEL",
    "BlockRelabel",
    "FrameWeigher",
    "LabelError",
    "LabelReport",
    "WeightConfig",
    "export_coco",
    "frame_file_name",
    "import_coco",
    "is_proposal",
    "label_auto",
    "measure_width_m",
    "measure_width_px",
    "parse_frame_file_name",
    "propose",
    "rewrite_labels",
    "shard_weights",
    "thin_candidates",
    "thin_id_lists",
    "thin_instance_ids",
    "thin_rows",
    "thin_weights",
]
