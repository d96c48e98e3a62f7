"""Exports of one side of a split, for other people's training code.

One HDF5 file (h5py) or zarr group per side with ``depth`` (the store's uint16 or float32
metres, stated in attrs), ``valid``, ``weight`` (seVAE pixel weights, float32),
``instances``, ``index`` (shard number and frame of each row; shard ids in attrs) and
``intrinsics`` per row; chunked one frame a chunk and compressed. Written under a temporary
name and renamed when complete, so an interrupted export never looks finished.
Described by ``schemas/export.schema.json``.
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import Any, Literal, cast

import h5py
import numpy as np
import zarr
from zarr.codecs import ZstdCodec

from depthkit import __version__
from depthkit.data.errors import DataError
from depthkit.data.splits import Side, load_split
from depthkit.label.weights import WeightConfig, thin_instance_ids, thin_weights
from depthkit.outputs import output_target, replacing_file, replacing_folder
from depthkit.progress import make_progress
from depthkit.store import FRAMES_PER_SHARD
from depthkit.store.schema import validate
from depthkit.store.store import Store, utc_now

__all__ = ["Export", "export_split", "open_export"]

Format = Literal["hdf5", "zarr"]
DepthDtype = Literal["uint16", "float32"]


def _attrs(
    store: Store,
    split: str,
    side: Side,
    depth_dtype: DepthDtype,
    shard_ids: list[str],
    cfg: WeightConfig,
    n: int,
    proposals: bool,
) -> dict[str, Any]:
    m = store.meta
    return {
        "format": "depthkit.export",
        "version": 1,
        "depthkit_version": __version__,
        "created": utc_now(),
        "store": store.path,
        "split": split,
        "side": side,
        "n_frames": n,
        "height": m.height,
        "width": m.width,
        "depth_dtype": depth_dtype,
        "depth_unit_m": m.depth_unit_m if depth_dtype == "uint16" else 1.0,
        "max_depth_m": m.max_depth_m,
        "shards": shard_ids,
        "weighting": {
            "w_const": cfg.w_const,
            "nu_min": cfg.nu_min,
            "p_min": cfg.p_min,
            "per": "image-instance",
            "proposals": proposals,  # machine-proposed thin objects weighed as thin
        },
    }


def export_split(
    store: Store,
    out: str | Path,
    *,
    split: str = "default",
    side: Side = "train",
    format: Format = "hdf5",
    depth_dtype: DepthDtype = "uint16",
    weights: WeightConfig | None = None,
    include_proposals: bool = False,
    overwrite: bool = False,
) -> Path:
    """Write one side of a split to `out`; returns the path written.

    Machine-proposed thin objects weigh as thin only with `include_proposals`, as in the loaders.
    """
    out = Path(out)
    if format not in ("hdf5", "zarr"):
        raise DataError(f"{out}: unknown export format {format!r} (hdf5 or zarr)")
    if depth_dtype not in ("uint16", "float32"):
        raise DataError(f"{out}: depth must be uint16 or float32, got {depth_dtype!r}")
    target = output_target(out, folder=format == "zarr")  # a device, fifo or socket: refused before any work
    if target.exists() and not overwrite:
        raise DataError(f"{out}: already exists (use --overwrite)")
    cfg = weights or WeightConfig()
    sel = load_split(store, split).frames(store, side)
    n = sum(len(f) for _, f in sel)
    if n == 0:
        raise DataError(f"{store.path}: split {split!r} has no {side} frames")
    h, w = store.meta.height, store.meta.width
    shard_ids = [sid for sid, _ in sel]
    attrs = _attrs(store, split, side, depth_dtype, shard_ids, cfg, n, include_proposals)
    validate(attrs, "export.schema.json", None, str(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    dtypes = {"depth": depth_dtype, "valid": "bool", "weight": "float32", "instances": "uint16"}
    # built under a temporary name, then moved over `out` in one step; a failure removes only that
    with replacing_folder(out) if format == "zarr" else replacing_file(out) as tmp:
        sink = _Sink(tmp, format, n, (h, w), dtypes, attrs)
        row = 0
        with make_progress() as progress, sink:
            task = progress.add_task(f"export {side}", total=n, rate="")
            for k, (sid, frames) in enumerate(sel):
                shard = store.shard(sid)
                thin_ids = thin_instance_ids(shard.objects(), 0, shard.n_frames, include_proposals=include_proposals)
                intr = shard.intrinsics
                for b in np.unique(frames // FRAMES_PER_SHARD):
                    blk = shard.read_block(["depth", "valid", "instances"], int(b))
                    base = int(b) * FRAMES_PER_SHARD
                    picks = frames[(frames >= base) & (frames < base + len(blk["depth"]))]
                    local = picks - base
                    inst = blk["instances"][local]
                    thin = [thin_ids[f] for f in picks]
                    weight = thin_weights(inst, thin, w_const=cfg.w_const, nu_min=cfg.nu_min, p_min=cfg.p_min)
                    depth = blk["depth"][local]
                    if depth_dtype == "float32":
                        depth = depth.astype(np.float32) * np.float32(store.meta.depth_unit_m)
                    m = len(picks)
                    sink.write(
                        row,
                        {
                            "depth": depth,
                            "valid": blk["valid"][local],
                            "weight": weight,
                            "instances": inst,
                            "index": np.stack([np.full(m, k), picks], axis=1).astype(np.int32),
                            "intrinsics": np.tile(np.asarray([intr.fx, intr.fy, intr.cx, intr.cy], np.float32), (m, 1)),
                        },
                    )
                    row += m
                    progress.advance(task, m)
    return out


class _Sink:
    def __init__(
        self, path: Path, format: Format, n: int, hw: tuple[int, int], dtypes: dict[str, str], attrs: dict[str, Any]
    ) -> None:
        self.format = format
        h, w = hw
        self.arrays: dict[str, Any] = {}
        if format == "hdf5":
            self.file: Any = h5py.File(path, "w")
            for name, dt in dtypes.items():
                self.arrays[name] = self.file.create_dataset(
                    name,
                    shape=(n, h, w),
                    dtype=dt,
                    chunks=(1, h, w),
                    compression="gzip",
                    compression_opts=1,
                    shuffle=True,
                )
            self.arrays["index"] = self.file.create_dataset("index", shape=(n, 2), dtype="int32")
            self.arrays["intrinsics"] = self.file.create_dataset("intrinsics", shape=(n, 4), dtype="float32")
            self.file.attrs["depthkit"] = _json(attrs)
        else:
            self.file = zarr.open_group(str(path), mode="w-", attributes={"depthkit": attrs})
            for name, dt in dtypes.items():
                self.arrays[name] = self.file.create_array(
                    name,
                    shape=(n, h, w),
                    dtype=dt,
                    chunks=(1, h, w),
                    shards=(FRAMES_PER_SHARD, h, w),
                    compressors=ZstdCodec(level=1),
                )
            self.arrays["index"] = self.file.create_array("index", shape=(n, 2), dtype="int32", chunks=(max(n, 1), 2))
            self.arrays["intrinsics"] = self.file.create_array(
                "intrinsics", shape=(n, 4), dtype="float32", chunks=(max(n, 1), 4)
            )
        self._small: dict[str, list[np.ndarray]] = {"index": [], "intrinsics": []}

    def write(self, row: int, data: dict[str, np.ndarray]) -> None:
        m = len(data["depth"])
        for name, values in data.items():
            if name in self._small:
                self._small[name].append(values)
            else:
                self.arrays[name][row : row + m] = values

    def __enter__(self) -> _Sink:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            for name, parts in self._small.items():
                self.arrays[name][:] = np.concatenate(parts)
        if self.format == "hdf5":
            self.file.close()


def _json(attrs: dict[str, Any]) -> str:
    import json

    return json.dumps(attrs)


class Export:
    """Read access to an export, HDF5 or zarr, lazily per row."""

    def __init__(self, path: str) -> None:
        self.path = path
        p = Path(path)
        if not p.exists():
            raise DataError(f"{path}: no such export")
        if p.is_dir():
            self.kind = "zarr"
            self.file: Any = zarr.open_group(path, mode="r")
            self.attrs: dict[str, Any] = dict(cast(dict[str, Any], self.file.attrs["depthkit"]))
        else:
            import json

            self.kind = "hdf5"
            try:
                self.file = h5py.File(path, "r")
                self.attrs = json.loads(self.file.attrs["depthkit"])
            except (OSError, KeyError):
                raise DataError(f"{path}: not a depthkit export") from None
        self.n = int(self.attrs["n_frames"])

    def row(self, i: int) -> dict[str, np.ndarray]:
        return {
            k: np.asarray(self.file[k][i]) for k in ("depth", "valid", "weight", "instances", "index", "intrinsics")
        }

    def close(self) -> None:
        if self.kind == "hdf5":
            self.file.close()

    def __enter__(self) -> Export:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_export(path: str | Path) -> Export:
    return Export(str(path))
