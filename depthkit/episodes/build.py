"""Datapoint sets in the store: built from episode shards, read back as arrays or a Dataset.

A set lives under ``datapoints/<name>/`` with arrays ``episode`` (position in the attrs'
``shards`` list), ``frame``, ``state``, ``actions``, ``labels``, ``flipped``, ``padded``; it
is written under ``.staging/`` and committed as a shard is (`publish`), so a set is either
complete or absent, and a killed rebuild leaves the old set or the new one. On an object
store a set is built in its lease and applied as a shard rewrite is (`depthkit.store.commit`):
readers skip it while it is swapped in, and `depthkit gc` finishes a killed swap.
"""

from __future__ import annotations

import warnings
from typing import Any, cast

import numpy as np
import zarr

from depthkit import __version__
from depthkit.episodes.datapoints import (
    Datapoints,
    PadMode,
    alternative_datapoints,
    balance,
    check_pad,
    concat,
    episode_datapoints,
    with_flips,
)
from depthkit.episodes.errors import EpisodeError
from depthkit.store import format as fmt
from depthkit.store.commit import apply_lease, delete_under, ensure_group, lease_path, mark_ready, take_lease
from depthkit.store.heartbeat import start_heartbeat
from depthkit.store.staging import publish, staging_dir
from depthkit.store.store import Store, utc_now

__all__ = ["EPISODE_VERSION", "build_datapoints", "datapoint_names", "episode_stats", "load_datapoints"]

EPISODE_VERSION = 1
ALTERNATIVE_ARRAYS = ("alt_reference", "alt_first_hit")
FIELDS = ("episode", "frame", "state", "actions", "labels", "flipped", "padded")


def _episode_arrays(store: Store, shard_id: str) -> dict[str, np.ndarray]:
    shard = store.shard(shard_id, fmt.EPISODES)
    version = int(shard.extra.get("episode_version", EPISODE_VERSION))
    if version > EPISODE_VERSION:
        raise EpisodeError(f"{store.path}/episodes/{shard_id}: episode format {version} is newer than this depthkit")
    names = ["state", "action", "reference", "yaw", "collided", "episode", "step"]
    names += [k for k in ALTERNATIVE_ARRAYS if shard.has(k)]
    return {k: np.asarray(shard.array(k)[:]) for k in names}


def build_datapoints(
    store: Store,
    *,
    name: str = "default",
    horizon: int | None = None,
    flip: bool = False,
    balance_ratio: float | None = None,
    seed: int = 0,
    v_max: float | None = None,
    pad: PadMode = "hold",
    alternatives: bool = True,
) -> Datapoints:
    """Datapoints of every episode shard, kept in the store as `name` (`pad`: see datapoints).

    Shards collected with alternatives add their counterfactual datapoints unless
    `alternatives` is False.
    """
    store.require_writable()
    check_pad(pad, str(store.path))
    shard_ids = store.shard_ids(fmt.EPISODES)
    if not shard_ids:
        raise EpisodeError(f"{store.path}: no episodes; run 'depthkit episodes collect' first")
    rng = np.random.default_rng(seed)
    parts: list[Datapoints] = []
    for k, sid in enumerate(shard_ids):
        collect = store.shard(sid, fmt.EPISODES).extra.get("config", {}).get("collect", {})
        T = horizon or int(collect.get("timing", {}).get("horizon", 15))
        vmax = v_max or float(collect.get("timing", {}).get("v_max", 2.0))
        arr = _episode_arrays(store, sid)
        with_alt = alternatives and "alt_reference" in arr
        flown = int(collect.get("timing", {}).get("horizon", 15))
        if with_alt and flown < T:
            raise EpisodeError(
                f"{store.path}/episodes/{sid}: alternatives were flown for a horizon of {flown} steps, not {T}"
            )
        for e in np.unique(arr["episode"]):
            rows = np.flatnonzero(arr["episode"] == e)
            rows = rows[np.argsort(arr["step"][rows])]
            parts.append(
                episode_datapoints(
                    arr["state"][rows],
                    arr["action"][rows],
                    arr["collided"][rows],
                    horizon=T,
                    v_max=vmax,
                    rng=rng,
                    episode=k,
                    frames=rows,
                    references=arr["reference"][rows],
                    yaws=arr["yaw"][rows],
                    pad=pad,
                )
            )
            if with_alt:
                parts.append(
                    alternative_datapoints(
                        arr["state"][rows],
                        arr["yaw"][rows],
                        arr["alt_reference"][rows],
                        arr["alt_first_hit"][rows],
                        horizon=T,
                        episode=k,
                        frames=rows,
                    )
                )
    dp = concat(parts)
    if flip:
        dp = with_flips(dp)
    if balance_ratio is not None:
        dp = balance(dp, balance_ratio, rng, v_max or 2.0, pad)
    if not len(dp):
        raise EpisodeError(f"{store.path}: the episodes give no datapoints (all too short for the horizon?)")
    _write(
        store,
        name,
        dp,
        {
            "shards": shard_ids,
            "horizon": int(dp.actions.shape[1]),
            "flip": flip,
            "balance": balance_ratio,
            "pad": pad,
            "alternatives": alternatives,
            "seed": seed,
        },
    )
    return dp


def _write(store: Store, name: str, dp: Datapoints, attrs: dict[str, Any]) -> None:
    if not name or "/" in name or name.startswith("."):
        raise EpisodeError(f"{store.path}: invalid datapoint set name {name!r}")
    meta: dict[str, Any] = attrs | {
        "n": len(dp),
        "positive_ratio": dp.positive_ratio,
        "created": utc_now(),
        "depthkit_version": __version__,
        "version": EPISODE_VERSION,
        "complete": True,  # as a shard's: on an object store a set is unlisted while it is swapped
    }
    if not store.is_local:
        _write_remote(store, name, dp, meta)
        return
    staging = staging_dir(store, name, "datapoints")
    grp = zarr.open_group(str(staging), mode="w-")
    _fill(grp, dp)
    grp.attrs[fmt.ATTRS_KEY] = meta
    # the store's one commit: a set replaced by a process killed between its two renames is
    # parked, and the next writable open (or `check --repair`) puts it back
    publish(store, staging, name, replace=True, root=fmt.DATAPOINTS)


def _fill(grp: zarr.Group, dp: Datapoints) -> None:
    for f in FIELDS:
        values = getattr(dp, f)
        arr = grp.create_array(f, shape=values.shape, dtype=values.dtype, chunks=values.shape or (1,))
        arr[...] = values


def _write_remote(store: Store, name: str, dp: Datapoints, meta: dict[str, Any]) -> None:
    """Build the set in its lease, mark it ready, then apply it over the old set (if any)."""
    zs = store.group.store
    ensure_group(zs, fmt.DATAPOINTS)
    heartbeat = start_heartbeat(store, lease_path(fmt.DATAPOINTS, name), "datapoints")  # first: gc sees it live
    try:
        lease = take_lease(store, fmt.DATAPOINTS, name, "datapoints")
        try:
            _fill(zarr.open_group(zs, path=lease, mode="r+"), dp)
            heartbeat.verify(f"{store.path}: datapoint set {name!r}")
            mark_ready(zs, lease, fmt.DATAPOINTS, name, meta, None)
        except BaseException:
            if not heartbeat.lost:  # a lease gc took is gc's to remove
                delete_under(zs, lease)
            raise
        apply_lease(store, lease)
    finally:
        heartbeat.release()


def _listed(group: zarr.Group) -> bool:
    """False for a set being swapped in on an object store (marked incomplete meanwhile)."""
    attrs = group.attrs.get(fmt.ATTRS_KEY)
    return not (isinstance(attrs, dict) and attrs.get("complete") is False)


def datapoint_names(store: Store) -> list[str]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if fmt.DATAPOINTS not in set(store.group.group_keys()):
            return []
        grp = store.group[fmt.DATAPOINTS]
        assert isinstance(grp, zarr.Group)
        return sorted(name for name, member in grp.groups() if _listed(member))


def load_datapoints(store: Store, name: str = "default") -> tuple[Datapoints, dict[str, Any]]:
    if name not in datapoint_names(store):
        raise EpisodeError(f"{store.path}: no datapoint set {name!r}; run 'depthkit episodes build'")
    grp = store.group[f"{fmt.DATAPOINTS}/{name}"]
    assert isinstance(grp, zarr.Group)
    attrs = dict(cast(dict[str, Any], grp.attrs[fmt.ATTRS_KEY]))
    if int(attrs.get("version", 1)) > EPISODE_VERSION:
        raise EpisodeError(f"{store.path}/datapoints/{name}: format {attrs['version']} is newer than this depthkit")
    values = {f: np.asarray(grp[f][...]) for f in FIELDS}  # type: ignore[index]
    return Datapoints(**values), attrs


def episode_stats(store: Store) -> dict[str, Any]:
    """Episodes, steps, collision rate, lengths and (per datapoint set) positive ratio."""
    lengths: list[int] = []
    ends: list[str] = []
    for sid in store.shard_ids(fmt.EPISODES):
        info = store.shard(sid, fmt.EPISODES).extra.get("episodes", {})
        lengths += list(info.get("lengths", []))
        ends += list(info.get("ends", []))
    n = len(lengths)
    sets = {}
    for name in datapoint_names(store):
        dp, attrs = load_datapoints(store, name)
        sets[name] = {"datapoints": len(dp), "positive_ratio": round(dp.positive_ratio, 4), "horizon": attrs["horizon"]}
    return {
        "episode_shards": len(store.shard_ids(fmt.EPISODES)),
        "episodes": n,
        "steps": int(sum(lengths)),
        "collision_rate": round(ends.count("collision") / n, 4) if n else 0.0,
        "length_mean": round(float(np.mean(lengths)), 2) if n else 0.0,
        "length_min": int(min(lengths)) if n else 0,
        "length_max": int(max(lengths)) if n else 0,
        "datapoint_sets": sets,
    }
