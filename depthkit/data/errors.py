"""Errors of splits, exports and loaders."""

from __future__ import annotations

from depthkit.errors import InputError

__all__ = ["DataError"]


class DataError(InputError):
    """A split, export or dataset request cannot be served."""
