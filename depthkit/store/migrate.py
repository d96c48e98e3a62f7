"""Store format migrations: the only way the format's names may change.

A migration upgrades a store by exactly one version, in place, and bumps the root
``version`` attribute last. Format 1 is the first version, so there is nothing to
migrate yet; the mechanism exists so that the next format change ships with its
migration rather than breaking readers.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, cast

import zarr

from depthkit.errors import StoreError, StoreVersionError
from depthkit.store import format as fmt

__all__ = ["MIGRATIONS", "migrate", "store_version"]

# version N -> function upgrading a store at version N to N + 1
MIGRATIONS: dict[int, Callable[[zarr.Group], None]] = {}


def store_version(path: str | os.PathLike[str]) -> int:
    try:
        group = zarr.open_group(str(path), mode="r")
    except (FileNotFoundError, zarr.errors.GroupNotFoundError):
        raise StoreError(f"{path}: no such store") from None
    attrs = group.attrs.get(fmt.ATTRS_KEY)
    if not isinstance(attrs, dict) or attrs.get("format") != fmt.FORMAT:
        raise StoreError(f"{path}: not a depthkit store")
    return int(attrs.get("version", 0))


def migrate(path: str | os.PathLike[str]) -> list[int]:
    """Upgrade the store at `path` to the current format; returns the versions passed through."""
    version = store_version(path)
    if version > fmt.VERSION:
        raise StoreVersionError(f"{path}: format version {version} is newer than this depthkit ({fmt.VERSION})")
    passed = []
    while version < fmt.VERSION:
        step = MIGRATIONS.get(version)
        if step is None:
            raise StoreVersionError(f"{path}: no migration from format version {version}")
        group = zarr.open_group(str(path), mode="r+")
        step(group)
        attrs = dict(cast(dict[str, Any], group.attrs[fmt.ATTRS_KEY]))
        attrs["version"] = version + 1
        group.attrs[fmt.ATTRS_KEY] = attrs
        passed.append(version)
        version += 1
    return passed
