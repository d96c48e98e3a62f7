"""The one error the labeling tools raise for inputs a user can fix."""

from __future__ import annotations

from depthkit.errors import InputError

__all__ = ["LabelError"]


class LabelError(InputError):
    """A labeling input (COCO file, threshold, shard choice) is unusable; the message names it."""
