"""Errors of the Rerun viewer path."""

from __future__ import annotations

from depthkit.errors import DepthkitError

__all__ = ["ViewError"]


class ViewError(DepthkitError, ValueError):
    """A view cannot be written as asked (no rerun-sdk, a bad selection, an unwritable file)."""
