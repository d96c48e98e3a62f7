"""Errors of the ingesters."""

from __future__ import annotations

from depthkit.errors import InputError

__all__ = ["IngestError"]


class IngestError(InputError):
    """A source file cannot be ingested; the message names the file and the problem."""
