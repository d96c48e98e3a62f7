"""What is in a store: shards, frames per source kind, labels, size and compression.

Frame shards, and a store of collision episodes (``depthkit episodes collect``): episode
shards with their episodes and steps, the CPN's datapoint sets, and which shards hold seVAE
latents. `summarize` reads any store through the few facts it needs, so a store opened through
zarr (`open_store`) and a local one read from its metadata files alone
(`depthkit.store.metadata`) give the same summary; `summarize_store` picks the fast reader
where it can, and imports neither zarr nor numpy then.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from math import prod
from typing import Any, Protocol

from depthkit.store import format as fmt
from depthkit.store.metadata import LocalStoreMeta, StoreMeta
from depthkit.store.parking import Parked

__all__ = ["summarize", "summarize_store"]

_ITEMSIZE = {"bool": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2, "int32": 4, "uint32": 4, "float32": 4}


class _Shard(Protocol):
    @property
    def id(self) -> str: ...
    @property
    def kind(self) -> str: ...
    @property
    def sequence(self) -> str: ...
    @property
    def n_frames(self) -> int: ...
    @property
    def attrs(self) -> dict[str, Any]: ...
    def labeled_frames(self) -> int: ...
    def nbytes_stored(self) -> int: ...
    def has(self, name: str) -> bool: ...


class _Unfinished(Protocol):
    def to_dict(self) -> dict[str, Any]: ...


class _Store(Protocol):
    @property
    def path(self) -> str: ...
    @property
    def meta(self) -> StoreMeta: ...
    def shards(self) -> Iterable[_Shard]: ...
    def shard_ids(self, root: str = ...) -> list[str]: ...
    def shard(self, shard_id: str, root: str = ...) -> _Shard: ...
    def stale_staging(self) -> list[str]: ...
    def unfinished(self) -> Sequence[_Unfinished]: ...
    def parked(self) -> list[Parked]: ...


def _raw_bytes(store: _Store, shard: _Shard) -> int:
    """The bytes of a shard's frame arrays and timestamps uncompressed."""
    per_frame = sum(
        prod((store.meta.height, store.meta.width, *trailing)) * _ITEMSIZE[dtype]
        for name, (dtype, trailing) in fmt.FRAME_ARRAYS.items()
        if shard.has(name)
    )
    return shard.n_frames * (per_frame + 8)


def _datapoint_sets(store: _Store) -> dict[str, int]:
    """Name -> datapoints of the CPN's datapoint sets (those being swapped in left out)."""
    if isinstance(store, LocalStoreMeta):
        return store.datapoint_sets()
    import zarr  # a store opened through zarr

    opened: Any = store  # a `Store`: its zarr group, which the metadata reader has not
    try:
        sets = zarr.open_group(opened.group.store, path=fmt.DATAPOINTS, mode="r")
    except (FileNotFoundError, zarr.errors.GroupNotFoundError):
        return {}
    out = {}
    for name, member in sets.groups():
        attrs = member.attrs.get(fmt.ATTRS_KEY, {})
        if isinstance(attrs, dict) and attrs.get("complete") is not False:
            out[name] = int(attrs.get("n", 0))
    return dict(sorted(out.items()))


def _episodes(store: _Store) -> dict[str, Any]:
    """Episode shards, their episodes, steps (one frame each), bytes, and those with latents."""
    shards = [store.shard(sid, fmt.EPISODES) for sid in store.shard_ids(fmt.EPISODES)]
    lengths = [n for shard in shards for n in shard.attrs.get("extra", {}).get("episodes", {}).get("lengths", [])]
    return {
        "shards": len(shards),
        "episodes": len(lengths),
        "steps": sum(shard.n_frames for shard in shards),
        "with_latents": sum(shard.has(fmt.LATENT_MU) for shard in shards),
        "bytes": sum(shard.nbytes_stored() for shard in shards),
        "raw_bytes": sum(_raw_bytes(store, shard) for shard in shards),
    }


def summarize(store: _Store) -> dict[str, Any]:
    """A JSON-ready summary of `store` (what ``depthkit info`` prints)."""
    kinds: dict[str, dict[str, int]] = {}
    shards = []
    stored = 0
    raw = 0
    with_latents = 0
    for shard in store.shards():
        n = shard.n_frames
        labeled = shard.labeled_frames()
        k = kinds.setdefault(shard.kind, {"shards": 0, "frames": 0, "labeled_frames": 0})
        k["shards"] += 1
        k["frames"] += n
        k["labeled_frames"] += labeled
        size = shard.nbytes_stored()
        stored += size
        raw += _raw_bytes(store, shard)
        with_latents += shard.has(fmt.LATENT_MU)
        shards.append(
            {
                "id": shard.id,
                "kind": shard.kind,
                "sequence": shard.sequence,
                "frames": n,
                "labeled_frames": labeled,
                "bytes": size,
            }
        )
    frames = sum(k["frames"] for k in kinds.values())
    episodes = _episodes(store)
    stored += episodes.pop("bytes")
    raw += episodes.pop("raw_bytes")
    return {
        "path": store.path,
        "format": fmt.FORMAT,
        "version": store.meta.version,
        "height": store.meta.height,
        "width": store.meta.width,
        "depth_unit_m": store.meta.depth_unit_m,
        "max_depth_m": store.meta.max_depth_m,
        "shards": len(shards),
        "frames": frames,
        "labeled_frames": sum(k["labeled_frames"] for k in kinds.values()),
        "kinds": kinds,
        "shards_with_latents": with_latents,
        "episodes": episodes,
        "datapoint_sets": _datapoint_sets(store),
        "bytes_on_disk": stored,
        "compression_ratio": round(raw / stored, 2) if stored else None,
        "stale_staging": store.stale_staging(),
        # claimed, never committed (object stores) and rewrite leases: 'depthkit gc' removes them
        "unfinished": [u.to_dict() for u in store.unfinished()],
        "parked": [
            {
                "shard": f"{p.root}/{p.shard_id}",
                "state": "missing" if p.missing else "obsolete" if p.replaced else "replacing",
            }
            for p in store.parked()
        ],
        "shard_list": shards,
    }


def summarize_store(path: str, storage_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """`summarize` of the store at `path`: from its metadata files if local, else through zarr.

    A local store whose files the metadata reader does not recognize is read through zarr
    too, so the answer (and any error) is the one `open_store` gives.
    """
    from depthkit.store.location import parse_location
    from depthkit.store.metadata import Unrecognized, open_local_metadata

    if parse_location(path, storage_options).is_local:
        try:
            return summarize(open_local_metadata(path))
        except Unrecognized:
            pass
    from depthkit.store.store import open_store  # zarr

    return summarize(open_store(path, storage_options=storage_options))
