"""Errors of collision episodes."""

from __future__ import annotations

from depthkit.errors import InputError

__all__ = ["EpisodeError"]


class EpisodeError(InputError):
    """Impossible episode parameters, or episode data that cannot be read."""
