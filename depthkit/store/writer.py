"""Building one shard and committing it atomically.

A writer owns its whole shard: it builds it in ``.staging/`` under a unique name, filling
whole zarr shards of 64 frames at a time (zarr corrupts data silently when two writers
touch one shard file), and commits it by one ``rename`` into ``shards/``. A killed writer
leaves only an invisible staging folder. The shard's attributes, with ``complete: true``
and the digests that bind every file to its place (`depthkit.store.digests`), are written
last, which is how object stores, without an atomic rename, commit: there the
writer claims the shard's name first and builds it in place (``--replace``: in the shard's
rewrite lease), as `depthkit.store.commit` describes.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import zarr
from zarr.codecs import Crc32cCodec, ZstdCodec

from depthkit import __version__
from depthkit.errors import InputError, ShardExistsError, StoreError
from depthkit.geometry import Intrinsics
from depthkit.store import format as fmt
from depthkit.store.blocks import write_block
from depthkit.store.commit import (
    apply_lease,
    claim_shard,
    copy_under,
    delete_under,
    ensure_group,
    lease_path,
    mark_ready,
    take_lease,
)
from depthkit.store.digests import shard_digests
from depthkit.store.heartbeat import Heartbeat, start_heartbeat
from depthkit.store.schema import validate
from depthkit.store.staging import discard, heartbeat_of, publish, staging_dir
from depthkit.store.store import Store, utc_now

__all__ = ["CHECKSUMMED", "FRAME_CODEC", "ShardWriter", "Source", "quantize_depth", "write_objects"]

# Chosen by bench/store.py: on disparity-quantised stereo depth, plain zstd level 1 gives a
# lossless ratio above 2 (blosc lz4/bitshuffle stays near 1.5) and decodes fastest of
# the codecs that do; it writes several times faster than HDF5 gzip. Format 2 appends a
# CRC32C to every chunk (4 bytes a frame), so damaged bytes are an error, never wrong
# pixels; bench/store.py prints what it costs.
FRAME_CODEC = (ZstdCodec(level=1), Crc32cCodec())
CHECKSUMMED = FRAME_CODEC  # the chain of every other array a writer makes


@dataclass(frozen=True)
class Source:
    kind: str
    uri: str
    sha256: str

    def to_dict(self) -> dict[str, str]:
        return {"kind": self.kind, "uri": self.uri, "sha256": self.sha256}


def quantize_depth(
    depth_m: np.ndarray, unit_m: float, max_depth_m: float, out: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Metres -> (uint16 store units, valid). Invalid: <= 0, NaN, inf, or beyond `max_depth_m`."""
    scaled = np.multiply(depth_m, np.float32(1.0 / unit_m), dtype=np.float32)
    scaled += np.float32(0.5)  # round half up by truncation below
    with np.errstate(invalid="ignore"):
        valid = (scaled >= 1.0) & (scaled <= np.float32(round(max_depth_m / unit_m) + 0.5))
    units = np.zeros(scaled.shape, np.uint16) if out is None else out
    if out is not None:
        units[...] = 0
    np.copyto(units, scaled, casting="unsafe", where=valid)
    return units, valid


@dataclass
class _Objects:
    frame: list[int] = field(default_factory=list)
    instance: list[int] = field(default_factory=list)
    pixels: list[int] = field(default_factory=list)
    width_m: list[float] = field(default_factory=list)
    thin: list[bool] = field(default_factory=list)
    label: list[str] = field(default_factory=list)


def write_objects(group: zarr.Group, columns: dict[str, Any]) -> None:
    """Write the objects table (columns of equal length) into `group`/objects."""
    table = group.create_group("objects", overwrite=True)
    n = len(columns["frame"])
    for name, dtype in fmt.OBJECT_COLUMNS.items():
        values = np.asarray(columns[name], dtype=object if dtype == "str" else dtype)
        if len(values) != n:
            raise InputError(f"objects column {name} has {len(values)} rows, expected {n}")
        arr = table.create_array(
            name, shape=(n,), dtype=str if dtype == "str" else dtype, chunks=(max(n, 1),), compressors=CHECKSUMMED
        )
        if n:
            arr[:] = values


class ShardWriter:
    """Append frames, then `commit()`; leaving the ``with`` block on an error discards all."""

    def __init__(
        self,
        store: Store,
        shard_id: str,
        *,
        source: Source,
        sequence: str,
        intrinsics: Intrinsics,
        with_color: bool = False,
        replace: bool = False,
        extra: dict[str, Any] | None = None,
        geometry: dict[str, Any] | None = None,
        root: str = fmt.SHARDS,
    ) -> None:
        store.require_writable()
        if not shard_id or "/" in shard_id or shard_id.startswith("."):
            raise InputError(f"{store.path}: invalid shard id {shard_id!r}")
        if source.kind not in fmt.SOURCE_KINDS:
            raise InputError(f"{store.path}: unknown source kind {source.kind!r}")
        if root not in (fmt.SHARDS, fmt.EPISODES):
            raise InputError(f"{store.path}: shards live under {fmt.SHARDS}/ or {fmt.EPISODES}/, not {root!r}")
        if not replace and shard_id in store.shard_ids(root):
            raise ShardExistsError(f"{store.path}: shard {shard_id!r} already exists (use --replace)")
        self.store = store
        self.shard_id = shard_id
        self.root = root
        self.replace = replace
        self.with_color = with_color
        self._attrs: dict[str, Any] = {
            "source": source.to_dict(),
            "sequence": sequence,
            "intrinsics": intrinsics.to_dict(),
            "n_frames": 0,
            "created": utc_now(),
            "depthkit_version": __version__,
            "complete": True,
            "labeled": False,
        }
        if extra:
            self._attrs["extra"] = extra
        if geometry:
            self._attrs["geometry"] = geometry
        meta = store.meta
        self._hw = (meta.height, meta.width)
        self._block: dict[str, np.ndarray] = {}
        self._timestamps: list[int] = []
        self._steps: dict[str, list[np.ndarray]] = {}  # small per-frame arrays (state, action, ...)
        self._objects = _Objects()
        self._n = 0  # frames appended
        self._flushed = 0  # frames handed to the background writer
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"depthkit-write-{shard_id}")
        self._pending: list[Future[None]] = []
        self._arrays: dict[str, zarr.Array] = {}
        self._closed = False
        self._heartbeats: list[Heartbeat] = []  # object stores; a local staging folder's is `staging_dir`'s
        if store.is_local:
            # never parents: a store removed meanwhile must not come back half made
            self._staging_path: Path | None = staging_dir(store, shard_id, "write", create_store_dirs=False)
            try:
                self._group = zarr.open_group(str(self._staging_path), mode="w-")
            except BaseException:  # a full disk, say: the folder zarr made is ours to remove
                discard(self._staging_path)
                self._pool.shutdown(wait=False)
                raise
        else:  # no atomic rename: claim the name, build in place, the "complete" marker comes last
            self._staging_path = None
            self._prefix = self._claim(store, root, shard_id, replace)
            self._group = zarr.open_group(store.group.store, path=self._prefix, mode="r+")

    def _claim(self, store: Store, root: str, shard_id: str, replace: bool) -> str:
        """On an object store: the group this writer builds in, claimed before any data is written."""
        zs = store.group.store
        held = lease_path(root, shard_id) if replace else f"{root}/{shard_id}"
        try:
            self._heartbeats.append(start_heartbeat(store, held, "write"))  # first: gc sees the claim live
            ensure_group(zs, root)
            if replace:
                return take_lease(store, root, shard_id, "replace")
            if not claim_shard(zs, held, "write"):
                raise ShardExistsError(f"{store.path}: shard {shard_id!r} is already there, committed or being written")
        except BaseException:
            self._pool.shutdown(wait=False)
            self._release()
            raise
        return held

    def _verify(self) -> None:
        """Every heartbeat still this writer's (renewed now): before each block and the commit."""
        local = [] if self._staging_path is None else [heartbeat_of(self._staging_path)]
        for heartbeat in self._heartbeats + [h for h in local if h is not None]:
            heartbeat.verify(f"{self.store.path}: shard {self.shard_id!r}")

    def _release(self) -> None:
        for heartbeat in self._heartbeats:
            heartbeat.release()

    # -- appending ----------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return self._n

    def append(
        self,
        depth_m: np.ndarray,
        *,
        timestamp_ns: int,
        valid: np.ndarray | None = None,
        instances: np.ndarray | None = None,
        color: np.ndarray | None = None,
        step: dict[str, Any] | None = None,
    ) -> int:
        """Add one frame already at store size; returns its index in the shard.

        `step` holds small per-frame values (e.g. an episode's ``state``, ``action``,
        ``collided``), stored as arrays of that name with the frame axis first.
        """
        h, w = self._hw
        if depth_m.shape != (h, w):
            raise InputError(f"{self.shard_id}: frame is {depth_m.shape}, store is {h}x{w}")
        j = self._n - self._flushed
        if j == 0:
            self._new_block()
        block = self._block
        depth, ok = quantize_depth(
            depth_m, self.store.meta.depth_unit_m, self.store.meta.max_depth_m, block["depth"][j]
        )
        if valid is not None:
            ok &= valid
            depth[~ok] = 0
        block["valid"][j] = ok
        if instances is None:
            block["instances"][j] = 0
        else:
            np.multiply(instances, ok, out=block["instances"][j], casting="unsafe")
        if self.with_color:
            if color is None or color.shape != (h, w, 3):
                raise InputError(f"{self.shard_id}: frame {self._n} lacks a {h}x{w}x3 colour image")
            block["color"][j] = color
        self._timestamps.append(int(timestamp_ns))
        if step:
            if self._n and set(step) != set(self._steps):
                raise InputError(
                    f"{self.shard_id}: frame {self._n} has step values {sorted(step)}, "
                    f"earlier frames {sorted(self._steps)}"
                )
            for key, value in step.items():
                self._steps.setdefault(key, []).append(np.asarray(value))
        index = self._n
        self._n += 1
        if self._n - self._flushed == fmt.FRAMES_PER_SHARD:
            self._flush()
        return index

    def _new_block(self) -> None:
        names = ["depth", "valid", "instances"] + (["color"] if self.with_color else [])
        self._block = {
            name: np.empty((fmt.FRAMES_PER_SHARD, *self._hw, *fmt.FRAME_ARRAYS[name][1]), fmt.FRAME_ARRAYS[name][0])
            for name in names
        }

    def set_source(self, source: Source, shard_id: str | None = None) -> None:
        """Bind the source (and the shard id derived from it) late, before commit.

        Lets an ingester hash a recording while decoding and writing it, instead of first.
        """
        if source.kind not in fmt.SOURCE_KINDS:
            raise InputError(f"{self.store.path}: unknown source kind {source.kind!r}")
        self._attrs["source"] = source.to_dict()
        if shard_id is not None:
            self.shard_id = shard_id

    def set_extra(self, **facts: Any) -> None:
        """Add source-specific facts to the shard's ``extra`` attributes before commit."""
        self._attrs.setdefault("extra", {}).update(facts)

    def set_attributes(self, **attrs: Any) -> None:
        """Set optional shard attributes of the format (``color_intrinsics``, ``extrinsics``) before commit."""
        self._attrs.update(attrs)

    def add_object(self, frame: int, instance: int, *, pixels: int, width_m: float, thin: bool, label: str) -> None:
        """One row of the objects table, for an instance id present in `frame`."""
        o = self._objects
        o.frame.append(frame)
        o.instance.append(instance)
        o.pixels.append(pixels)
        o.width_m.append(width_m)
        o.thin.append(thin)
        o.label.append(label)

    def _flush(self) -> None:
        if self._n == self._flushed:
            return
        start, stop = self._flushed, self._n
        blocks = {name: block[: stop - start] for name, block in self._block.items()}
        self._block = {}
        self._flushed = stop
        self._raise_pending_errors()
        while len(self._pending) >= 2:  # backpressure: a slow disk holds the producer back, not memory
            self._pending.pop(0).result()
        self._pending.append(self._pool.submit(self._write_block, start, stop, blocks))

    def _raise_pending_errors(self) -> None:
        done = [f for f in self._pending if f.done()]
        for f in done:
            f.result()
            self._pending.remove(f)

    def _write_block(self, start: int, stop: int, blocks: dict[str, np.ndarray]) -> None:
        self._verify()  # a writer frozen while gc took its staging writes nothing more
        h, w = self._hw
        for name, block in blocks.items():
            arr = self._arrays.get(name)
            if arr is None:
                dtype, trailing = fmt.FRAME_ARRAYS[name]
                arr = self._group.create_array(
                    name,
                    shape=(stop, h, w, *trailing),
                    chunks=(1, h, w, *trailing),
                    shards=(fmt.FRAMES_PER_SHARD, h, w, *trailing),
                    dtype=dtype,
                    compressors=FRAME_CODEC,
                    fill_value=0,
                    dimension_names=("frame", "y", "x", *(("channel",) if trailing else ())),
                )
                self._arrays[name] = arr
            else:
                arr.resize((stop, h, w, *fmt.FRAME_ARRAYS[name][1]))
            write_block(arr, start // fmt.FRAMES_PER_SHARD, block)

    # -- finishing ----------------------------------------------------------------------
    def commit(self) -> str:
        """Finish writing and make the shard visible in one step; returns its id."""
        if self._closed:
            raise StoreError(f"{self.store.path}: shard {self.shard_id} is already closed")
        if self._n == 0:
            raise InputError(f"{self.shard_id}: no frames to commit")
        self._flush()
        self._pool.shutdown(wait=True)
        for f in self._pending:
            f.result()
        self._verify()
        ts = self._group.create_array(
            "timestamp_ns", shape=(self._n,), dtype="int64", chunks=(max(self._n, 1),), compressors=CHECKSUMMED
        )
        ts[:] = np.asarray(self._timestamps, dtype=np.int64)
        for key, values in self._steps.items():
            stacked = np.stack(values)
            arr = self._group.create_array(
                key, shape=stacked.shape, dtype=stacked.dtype, chunks=stacked.shape, compressors=CHECKSUMMED
            )
            arr[...] = stacked
        write_objects(self._group, vars(self._objects))
        self._attrs["n_frames"] = self._n
        self._attrs["labeled"] = any(self._objects.thin)
        self._attrs[fmt.DIGESTS] = shard_digests(self._group, self.root, self.shard_id)  # bind files to places
        validate(self._attrs, "store.schema.json", "shard", f"{self.store.path}/{self.root}/{self.shard_id}")
        if self._staging_path is None:
            self._commit_in_place()
            return self.shard_id
        self._group.attrs[fmt.ATTRS_KEY] = self._attrs  # the commit marker comes last
        self._closed = True
        publish(self.store, self._staging_path, self.shard_id, replace=self.replace, root=self.root)
        return self.shard_id

    def _commit_in_place(self) -> None:
        """Commit on an object store: the marker on the claimed shard, or the lease applied.

        An id bound late (`set_source`) or a ``replace`` decided late means the data sit
        elsewhere than the final name: they are copied there (by the server, on S3) first.
        """
        zs = self.store.group.store
        target = f"{self.root}/{self.shard_id}"
        try:
            if self._prefix == target:  # claimed at the start: nothing else can be there
                self._verify()
                self._group.attrs[fmt.ATTRS_KEY] = self._attrs  # the commit marker comes last
                self._closed = True
                self._release()
                return
            held = lease_path(self.root, self.shard_id) if self.replace else target
            if all(h.held != held for h in self._heartbeats):  # an id or replace decided late
                self._heartbeats.append(start_heartbeat(self.store, held, "write"))
            if not self.replace:
                if not claim_shard(zs, target, "write"):
                    raise ShardExistsError(
                        f"{self.store.path}: shard {self.shard_id!r} was committed by another writer"
                    )
                copy_under(zs, self._prefix, target)
                self._verify()
                zarr.open_group(zs, path=target, mode="r+").attrs[fmt.ATTRS_KEY] = self._attrs
                delete_under(zs, self._prefix)
                self._closed = True
                self._release()
                return
            lease = lease_path(self.root, self.shard_id)
            if self._prefix != lease:
                take_lease(self.store, self.root, self.shard_id, "replace")
                copy_under(zs, self._prefix, lease)
                delete_under(zs, self._prefix)
                self._prefix = lease
            self._verify()
            mark_ready(zs, lease, self.root, self.shard_id, self._attrs, None)
            self._closed = True  # from here the rewrite is finished by this writer or by 'depthkit gc'
            apply_lease(self.store, lease)
            self._release()
        except BaseException:
            if not self._closed:
                self.abort()
            self._release()
            raise

    def abort(self) -> None:
        """Discard everything written so far."""
        if self._closed:
            return
        self._closed = True
        self._pool.shutdown(wait=True, cancel_futures=True)
        if self._staging_path is not None:
            discard(self._staging_path)
        elif not any(h.lost for h in self._heartbeats):  # only what this writer still holds
            delete_under(self.store.group.store, self._prefix)
        self._release()

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is not None or not self._closed:
            self.abort()
