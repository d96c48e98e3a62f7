"""Errors that depthkit raises for problems a user can fix.

Every error here carries a one-line message that names the file or store and what is
wrong; the CLI prints it and exits with code 2. They subclass the built-in types people
already catch (``ValueError``, ``FileNotFoundError``) so that library users need not learn
new ones.
"""

from __future__ import annotations

__all__ = [
    "CorruptDataError",
    "DepthkitError",
    "InputError",
    "ShardExistsError",
    "StagingLostError",
    "StoreError",
    "StoreNotFoundError",
    "StoreVersionError",
]


class DepthkitError(Exception):
    """Base class of every user-facing depthkit error."""


class InputError(DepthkitError, ValueError):
    """An argument or input file is unusable."""


class StoreError(DepthkitError, ValueError):
    """A store is missing, malformed or not writable as asked."""


class CorruptDataError(StoreError):
    """Stored bytes fail their checksum or do not decode: the message names the shard,
    array and frame, so the damaged shard can be re-ingested or restored."""


class StoreNotFoundError(StoreError, FileNotFoundError):
    """No store exists at the given location."""


class StoreVersionError(StoreError):
    """The store was written by a newer depthkit format than this one reads."""


class ShardExistsError(StoreError, FileExistsError):
    """A shard with that id is already committed."""


class StagingLostError(StoreError):
    """What a writer built was removed before it committed (by ``depthkit gc``, after the
    writer had stopped renewing its heartbeat): nothing was committed."""
