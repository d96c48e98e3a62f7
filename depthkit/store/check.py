"""``depthkit check``: is every shard of a store what the format promises?

Without ``deep`` only metadata is read: the attributes of every shard against the schema,
completeness, array shapes, dtypes and codec chains, every array's digests (from the shard
indexes and chunk checksums: a file swapped, replaced or deleted), the objects table and
the datapoint indices. With ``deep`` every chunk is fetched, its CRC32C checked and its frames decoded,
and the two promises readers rely on are checked per frame: depth is 0 exactly where
``valid`` is false, and every instance id in a map has its row in the objects table.
``repair`` reinstates shards parked by a killed ``--replace``; it changes nothing else.
Uncommitted shards (a writer at work, or one killed on an object store) are never read:
they are noted, not checked, and ``depthkit gc`` removes them.
"""

from __future__ import annotations

import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import zarr

from depthkit.errors import CorruptDataError, StoreError
from depthkit.store import format as fmt
from depthkit.store.blocks import checksummed, read_encoded_block, read_frames
from depthkit.store.members import child_names, open_member
from depthkit.store.shard import Shard
from depthkit.store.store import Store, open_store, recover_parked

__all__ = ["CheckReport", "ShardReport", "check_store"]

REQUIRED = ("depth", "valid", "instances", "timestamp_ns")
MAX_LISTED = 20  # problems printed per shard
DATAPOINT_FIELDS = ("episode", "frame", "state", "actions", "labels", "flipped", "padded")


@dataclass
class ShardReport:
    """What `check_store` found in one shard (or datapoint set)."""

    path: str  # shards/<id>, episodes/<id> or datapoints/<name>
    frames: int = 0
    decoded: int = 0  # frames decoded and checksummed (deep only)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


@dataclass
class CheckReport:
    store: str
    deep: bool
    rows: list[ShardReport] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  # store-wide
    notes: list[str] = field(default_factory=list)  # not wrong, worth knowing
    repaired: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems and all(r.ok for r in self.rows)

    def table(self) -> str:
        """The report as an aligned text table, one row per shard, problems indented below."""
        width = max([len(r.path) for r in self.rows] + [5])
        lines = [f"{'shard':<{width}}  {'frames':>7}  {'decoded':>7}  status"]
        for r in self.rows:
            decoded = str(r.decoded) if self.deep and r.path.split("/")[0] != fmt.DATAPOINTS else "-"
            status = "ok" if r.ok else f"{len(r.problems)} problem(s)"
            lines.append(f"{r.path:<{width}}  {r.frames:>7}  {decoded:>7}  {status}")
            lines += [f"    {p}" for p in r.problems[:MAX_LISTED]]
            if len(r.problems) > MAX_LISTED:
                lines.append(f"    ... and {len(r.problems) - MAX_LISTED} more")
        lines += [f"store: {p}" for p in self.problems]
        lines += [f"note: {n}" for n in self.notes]
        lines += [f"repaired: {n}" for n in self.repaired]
        bad = sum(not r.ok for r in self.rows) + bool(self.problems)
        lines.append(f"{len(self.rows)} checked, {bad} with problems" + (" (deep)" if self.deep else ""))
        return "\n".join(lines)


def _members(store: Store, root: str, report: CheckReport) -> list[tuple[str, zarr.Group]]:
    """The groups under `root`; metadata that does not parse is a problem of its own row."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            grp = zarr.open_group(store.group.store, path=root, mode="r")
        except (FileNotFoundError, zarr.errors.GroupNotFoundError):
            return []
        except (ValueError, TypeError) as exc:
            report.problems.append(f"{root}/zarr.json: not valid zarr metadata ({str(exc).splitlines()[0]})")
            return []
        found = []
        for name in child_names(grp):
            try:
                member = open_member(grp, name, f"{store.path}/{root}")
            except StoreError as exc:
                row = ShardReport(f"{root}/{name}")
                row.problems.append(str(exc).removeprefix(f"{store.path}/{root}/{name}/"))
                report.rows.append(row)
                continue
            if isinstance(member, zarr.Group):
                found.append((name, member))
        return found


def _native(arr: zarr.Array) -> np.dtype[Any]:
    dtype: Any = arr.dtype
    return np.dtype(dtype.to_native_dtype() if hasattr(dtype, "to_native_dtype") else dtype)


def _check_arrays(shard: Shard, store: Store, report: ShardReport) -> list[str]:
    """Shapes, dtypes, layout and checksums of the frame arrays; returns those fit to decode."""
    h, w, n = store.meta.height, store.meta.width, shard.n_frames
    for name in REQUIRED:
        if name not in shard.array_names:
            report.problems.append(f"array {name} is missing")
    usable = []
    for name, (dtype, trailing) in fmt.FRAME_ARRAYS.items():
        if name not in shard.array_names:
            continue
        arr = shard.array(name, checked=False)
        bad = len(report.problems)
        if tuple(arr.shape) != (n, h, w, *trailing):
            report.problems.append(f"{name} has shape {tuple(arr.shape)}, expected {(n, h, w, *trailing)}")
        if _native(arr) != np.dtype(dtype):
            report.problems.append(f"{name} is {_native(arr)}, expected {dtype}")
        if arr.shards is None or arr.shards[0] != fmt.FRAMES_PER_SHARD or arr.chunks[0] != 1:
            report.problems.append(f"{name} is not sharded as {fmt.FRAMES_PER_SHARD} frames of one chunk each")
        if not checksummed(arr):
            report.problems.append(f"{name} has no checksums (format 1 layout: run 'depthkit migrate')")
        if len(report.problems) == bad:
            usable.append(name)
    if "timestamp_ns" in shard.array_names:
        ts = shard.array("timestamp_ns", checked=False)
        if tuple(ts.shape) != (n,) or _native(ts) != np.int64:
            report.problems.append(f"timestamp_ns is {_native(ts)} {tuple(ts.shape)}, expected int64 {(n,)}")
    return usable


def _check_digests(shard: Shard, report: ShardReport) -> None:
    """Every array's blocks against the digests recorded at commit: read from the indexes, no decoding."""
    prefix = f"{shard.label}/"
    present = set(shard.stored_arrays())
    for name in sorted(present - set(shard.digests)):
        report.problems.append(f"{name} has no digest (added to the shard after its commit?)")
    for name in sorted(shard.digests):
        if name not in present:
            if f"array {name} is missing" not in report.problems:
                report.problems.append(f"array {name} is missing (its digests are recorded)")
            continue
        try:
            shard.verify(name)
        except CorruptDataError as exc:
            report.problems.append(str(exc).removeprefix(prefix).split("; ")[0])


def _check_objects(shard: Shard, report: ShardReport) -> dict[str, np.ndarray] | None:
    try:
        obj = shard.objects(verify=False)  # its digests are `_check_digests`'s
    except (KeyError, StoreError) as exc:
        report.problems.append(f"objects table unreadable: {exc}")
        return None
    lengths = {c: len(v) for c, v in obj.items()}
    if len(set(lengths.values())) > 1:
        report.problems.append(f"objects columns differ in length: {lengths}")
        return None
    frame, inst = obj["frame"].astype(np.int64), obj["instance"].astype(np.int64)
    if len(frame) and (frame.min() < 0 or frame.max() >= shard.n_frames):
        report.problems.append(f"objects rows name frames outside 0..{shard.n_frames - 1}")
    if (inst < 1).any():
        report.problems.append("objects rows with instance 0 (0 means no object)")
    if len(np.unique(frame * 65536 + inst)) != len(frame):
        report.problems.append("objects table has duplicate (frame, instance) rows")
    if (obj["pixels"] < 0).any():
        report.problems.append("objects rows with negative pixel counts")
    return obj


def _deep_block(shard: Shard, names: list[str], block: int, rows: dict[int, set[int]]) -> tuple[int, list[str]]:
    """Decode and checksum every frame of one block; (frames decoded, problems)."""
    problems: list[str] = []
    prefix = f"{shard.store.path}/{shard.root}/{shard.id}/"
    encoded = {}
    for name in names:
        try:
            encoded[name] = read_encoded_block(shard.array(name, checked=False), block, shard.where(name))
        except CorruptDataError as exc:
            problems.append(str(exc).removeprefix(prefix).split("; ")[0])
    if not encoded:
        return 0, problems
    n = min(len(e) for e in encoded.values())
    start = block * fmt.FRAMES_PER_SHARD
    decoded = 0
    for j in range(n):
        frame: dict[str, np.ndarray] = {}
        for name, eb in encoded.items():
            try:
                frame[name] = eb.decode(j)
            except CorruptDataError as exc:
                problems.append(str(exc).removeprefix(prefix).split("; ")[0])
        if len(frame) == len(encoded):
            decoded += 1
        if "depth" in frame and "valid" in frame and not np.array_equal(frame["depth"] > 0, frame["valid"]):
            problems.append(f"depth: frame {start + j} is not 0 exactly where valid is false")
        if "instances" in frame:
            present = np.flatnonzero(np.bincount(frame["instances"].ravel()))
            missing = set(present[present > 0].tolist()) - rows.get(start + j, set())
            if missing:
                problems.append(f"instances: frame {start + j} has ids {sorted(missing)} with no objects row")
    return decoded, problems


def _check_shard(
    store: Store, root: str, sid: str, group: zarr.Group, deep: bool, pool: ThreadPoolExecutor
) -> ShardReport:
    report = ShardReport(f"{root}/{sid}")
    try:
        shard = Shard(store, sid, group, root)
    except StoreError as exc:
        report.problems.append(str(exc).removeprefix(f"{store.path}/{root}/{sid}: "))
        return report
    report.frames = shard.n_frames
    try:
        names = _check_arrays(shard, store, report)
        _check_digests(shard, report)
        obj = _check_objects(shard, report)
    except StoreError as exc:  # an array's or table's metadata that does not parse
        report.problems.append(str(exc).removeprefix(f"{shard.label}/"))
        return report
    if not deep:
        return report
    rows: dict[int, set[int]] = {}
    if obj is not None:
        for f, i in zip(obj["frame"].tolist(), obj["instance"].tolist(), strict=True):
            rows.setdefault(int(f), set()).add(int(i))
    frame_arrays = set(fmt.FRAME_ARRAYS)
    for name in sorted(shard.array_names - frame_arrays):  # timestamps, latents, per-step arrays
        arr = shard.array(name, checked=False)
        try:
            values = np.asarray(read_frames(arr, 0, arr.shape[0], shard.where(name)) if arr.ndim else arr[...])
        except CorruptDataError as exc:
            report.problems.append(str(exc).removeprefix(f"{store.path}/{root}/{sid}/").split("; ")[0])
            continue
        if values.dtype.kind == "f" and not np.isfinite(values).all():  # an episode's states, latents
            report.problems.append(f"{name} holds {int(np.count_nonzero(~np.isfinite(values)))} NaN or inf values")
    if "instances" not in names:
        rows = {}
    futures = [pool.submit(_deep_block, shard, names, b, rows) for b in range(shard.n_blocks)] if names else []
    for fut in futures:
        decoded, problems = fut.result()
        report.decoded += decoded
        report.problems += problems
    return report


def _check_datapoints(store: Store, name: str, group: zarr.Group, episodes: dict[str, int]) -> ShardReport:
    report = ShardReport(f"{fmt.DATAPOINTS}/{name}")
    attrs = cast(dict[str, Any], group.attrs.get(fmt.ATTRS_KEY, {}))
    shards = attrs.get("shards")
    if not isinstance(shards, list):
        report.problems.append("attributes lack the list of episode shards")
        return report
    missing = [s for s in shards if s not in episodes]
    if missing:
        report.problems.append(f"names episode shards not in the store: {missing[:3]}")
    arrays = dict(group.arrays())
    absent = [f for f in DATAPOINT_FIELDS if f not in arrays]
    if absent:
        report.problems.append(f"arrays missing: {absent}")
        return report
    m = {f: arrays[f].shape[0] for f in DATAPOINT_FIELDS}
    report.frames = m["episode"]
    if len(set(m.values())) > 1:
        report.problems.append(f"arrays differ in length: {m}")
        return report
    where = f"{store.path}/{fmt.DATAPOINTS}/{name}"
    try:
        episode = read_frames(arrays["episode"], 0, m["episode"], f"{where}/episode").astype(np.int64)
        frame = read_frames(arrays["frame"], 0, m["frame"], f"{where}/frame").astype(np.int64)
    except CorruptDataError as exc:
        report.problems.append(str(exc).removeprefix(f"{where}/").split("; ")[0])
        return report
    if len(episode) and (episode.min() < 0 or episode.max() >= len(shards)):
        report.problems.append(f"episode indices outside 0..{len(shards) - 1}")
        return report
    limits = np.array([episodes.get(s, 0) for s in shards], dtype=np.int64)
    if len(frame) and ((frame < 0) | (frame >= limits[episode])).any():
        bad = int(np.count_nonzero((frame < 0) | (frame >= limits[episode])))
        report.problems.append(f"{bad} frame indices beyond their episode's frames")
    return report


def check_store(
    path: str | os.PathLike[str],
    *,
    deep: bool = False,
    repair: bool = False,
    workers: int = 2,
    storage_options: dict[str, Any] | None = None,
) -> CheckReport:
    """Check the store at `path` (see the module's docstring); `repair` needs a writable store."""
    spath = str(path)
    store = open_store(spath, "r", storage_options)
    report = CheckReport(spath, deep)
    if repair and store.is_local:
        try:
            reinstated, deleted = recover_parked(store.local_path)
        except OSError as exc:
            raise StoreError(f"{spath}: cannot repair ({exc.strerror})") from None
        report.repaired += [f"reinstated {s}" for s in reinstated] + [f"deleted obsolete {d}" for d in deleted]
    for p in store.parked():
        if p.missing:
            report.problems.append(f"{p.root}/{p.shard_id} is missing, parked by a killed --replace: run with --repair")
    stale = store.stale_staging()
    if stale:
        report.notes.append(f"{len(stale)} unfinished folder(s) in {fmt.STAGING}/ from killed writers (never read)")
    unfinished = store.unfinished()
    if unfinished:
        report.notes.append(
            f"{len(unfinished)} unfinished shard(s) or rewrite(s) from writers at work or killed (never read; "
            "'depthkit gc' removes them once old): " + ", ".join(u.path for u in unfinished[:5])
        )
    episodes: dict[str, int] = {}
    with ThreadPoolExecutor(max(1, workers), thread_name_prefix="depthkit-check") as pool:
        for root in (fmt.SHARDS, fmt.EPISODES):
            for sid, group in _members(store, root, report):
                if cast(dict[str, Any], group.attrs.get(fmt.ATTRS_KEY, {})).get("complete") is not True:
                    continue  # uncommitted: listed in the notes above, never read
                row = _check_shard(store, root, sid, group, deep, pool)
                report.rows.append(row)
                if root == fmt.EPISODES and row.ok:
                    episodes[sid] = row.frames
    for name, group in _members(store, fmt.DATAPOINTS, report):
        if cast(dict[str, Any], group.attrs.get(fmt.ATTRS_KEY, {})).get("complete") is False:
            continue  # being swapped in on an object store: in the notes above
        try:
            report.rows.append(_check_datapoints(store, name, group, episodes))
        except (ValueError, TypeError) as exc:  # an array's metadata that does not parse
            row = ShardReport(f"{fmt.DATAPOINTS}/{name}")
            row.problems.append(f"metadata does not parse ({str(exc).splitlines()[0]})")
            report.rows.append(row)
    return report
