"""Reading the NYU Depth v2 labeled file (MATLAB v7.3 = HDF5) and the official splits (MATLAB v5).

h5py sees MATLAB arrays transposed: a 480x640 image is stored as (640, 480), colour as
(3, 640, 480), and a stack of N of them with N first. `LabeledFile` checks the layout once
and then hands out one frame at a time in image order (rows, columns[, RGB]).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import h5py
import numpy as np
import scipy.io
from scipy.io.matlab import MatReadError

from depthkit.errors import InputError
from depthkit.ingest.errors import IngestError
from depthkit.ranges import parse_range

__all__ = [
    "HEIGHT",
    "REQUIRED",
    "VALID_COLS",
    "VALID_ROWS",
    "WIDTH",
    "LabeledFile",
    "RawFrame",
    "parse_frames",
    "read_splits",
]

HEIGHT, WIDTH = 480, 640
# The toolbox's projection mask, 0-based half-open: rows 45:471 and columns 41:601 in MATLAB.
VALID_ROWS = (44, 471)
VALID_COLS = (40, 601)
REQUIRED = ("depths", "rawDepths", "images", "labels", "instances", "names", "scenes")
_MAT5_MAGIC = b"MATLAB 5.0 MAT-file"
_CHUNK_CACHE = 256 << 20  # most chunk cache for one dataset whose chunks span several frames
_MAX_LINK_HOPS = 16  # soft links followed before a chain counts as a loop
_MAX_INSTANCE = 0xFFFF  # instance numbers share a 32-bit key with the class (16 bits each)


@dataclass(frozen=True)
class RawFrame:
    """One labeled frame in image orientation at 480x640."""

    depth_filled: np.ndarray  # float32 metres, in-painted
    depth_raw: np.ndarray  # float32 metres, 0 = missing
    color: np.ndarray  # uint8 (480, 640, 3) RGB
    labels: np.ndarray  # class index, 0 = unlabeled
    instances: np.ndarray  # instance number within its class


def _head(path: Path, n: int = 128) -> bytes:
    with open(path, "rb") as fh:
        return fh.read(n)


def _require_file(path: Path) -> None:
    if not path.exists():
        raise IngestError(f"{path}: no such file")
    if not path.is_file():
        raise IngestError(f"{path}: not a file")


def _in_file(f: h5py.File, key: str, path: Path) -> h5py.Group | h5py.Dataset:
    """`f[key]`, refused unless its data is in this file.

    An external link (or a soft link leading to one) would read whatever file it names, a
    soft link that loops or dangles ends in h5py's RuntimeError or KeyError, and a dataset
    with external or virtual storage reads other files too: each is one line instead.
    """
    name = key
    for _ in range(_MAX_LINK_HOPS):
        link = f.get(name, getlink=True)
        if isinstance(link, h5py.ExternalLink):
            raise IngestError(
                f"{path}: '{key}' is an external link to {link.filename}:{link.path}; the arrays must be in the file"
            )
        if not isinstance(link, h5py.SoftLink):
            break
        name = link.path
    else:
        raise IngestError(f"{path}: '{key}' is a soft link that loops (more than {_MAX_LINK_HOPS} links)")
    try:
        obj = f[key]
    except (KeyError, RuntimeError, OSError, ValueError):
        raise IngestError(f"{path}: '{key}' is a soft link to {name!r}, which is not in the file") from None
    if isinstance(obj, h5py.Dataset) and (obj.external or obj.is_virtual):
        raise IngestError(f"{path}: '{key}' keeps its data in other files (external or virtual dataset)")
    return obj


def _decode_chars(f: h5py.File, ref: h5py.Reference, where: str, path: Path) -> str:
    try:
        obj = f[ref]
    except (ValueError, KeyError, TypeError):
        raise IngestError(f"{path}: {where} is a broken object reference") from None
    if not isinstance(obj, h5py.Dataset):
        raise IngestError(f"{path}: {where} does not refer to a character array")
    if int(obj.attrs.get("MATLAB_empty", 0)):
        return ""
    data = np.asarray(obj[()])
    if data.dtype.kind not in "ui":
        raise IngestError(f"{path}: {where} is {data.dtype}, expected uint16 characters")
    return "".join(chr(int(c)) for c in data.ravel(order="F"))


def _ref_strings(f: h5py.File, key: str, n: int | None, path: Path) -> list[str]:
    ds = _in_file(f, key, path)
    if not isinstance(ds, h5py.Dataset) or h5py.check_dtype(ref=ds.dtype) is not h5py.Reference:
        raise IngestError(f"{path}: '{key}' is not a cell array of strings (object references)")
    if ds.ndim != 2 or 1 not in ds.shape:
        raise IngestError(f"{path}: '{key}' has shape {ds.shape}, expected (1, n)")
    if n is not None and ds.size != n:
        raise IngestError(f"{path}: '{key}' has {ds.size} entries but the file has {n} frames")
    refs = np.asarray(ds[()]).ravel()
    return [_decode_chars(f, r, f"'{key}'[{i}]", path) for i, r in enumerate(refs)]


def _with_frame_cache(f: h5py.File, key: str, ds: h5py.Dataset) -> h5py.Dataset:
    """`ds` reopened with a chunk cache that holds what one frame touches, and no more.

    Frames are read in order, so a chunk is only worth keeping while later frames share it
    (chunks spanning several frames); otherwise the cache would just fill up with old frames.
    """
    if ds.chunks is None or ds.chunks[0] <= 1:
        nbytes = 0
    else:
        per_frame = int(np.prod([-(-n // c) for n, c in zip(ds.shape[1:], ds.chunks[1:], strict=True)]))
        nbytes = min(per_frame * int(np.prod(ds.chunks)) * ds.dtype.itemsize + (1 << 20), _CHUNK_CACHE)
    dapl = h5py.h5p.create(h5py.h5p.DATASET_ACCESS)
    dapl.set_chunk_cache(10007, nbytes, 1.0)
    return h5py.Dataset(h5py.h5d.open(f.id, key.encode(), dapl=dapl))


class LabeledFile:
    """An open, checked ``nyu_depth_v2_labeled.mat``; use as a context manager."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        _require_file(self.path)
        if not h5py.is_hdf5(self.path):
            if _head(self.path).startswith(_MAT5_MAGIC):
                raise IngestError(
                    f"{self.path}: is a MATLAB v5 .mat file; the NYU labeled file must be MATLAB v7.3 (HDF5)"
                )
            raise IngestError(f"{self.path}: not an HDF5 file (expected the MATLAB v7.3 nyu_depth_v2_labeled.mat)")
        try:
            self._f = h5py.File(self.path, "r")
        except OSError as exc:
            raise IngestError(f"{self.path}: cannot be read as HDF5 ({exc})") from None
        try:
            self._check()
        except BaseException:
            self._f.close()
            raise

    def _check(self) -> None:
        f, p = self._f, self.path
        missing = [k for k in REQUIRED if k not in f]
        if missing:
            raise IngestError(f"{p}: missing {', '.join(repr(k) for k in missing)} (not the NYU labeled file?)")
        arrays = {k: _in_file(f, k, p) for k in ("depths", "rawDepths", "images", "labels", "instances")}
        for k, ds in arrays.items():
            if not isinstance(ds, h5py.Dataset):
                raise IngestError(f"{p}: '{k}' is not an array")
            arrays[k] = _with_frame_cache(f, k, ds)
        n = arrays["depths"].shape[0] if arrays["depths"].ndim == 3 else -1
        expect = {
            "depths": (n, WIDTH, HEIGHT),
            "rawDepths": (n, WIDTH, HEIGHT),
            "images": (n, 3, WIDTH, HEIGHT),
            "labels": (n, WIDTH, HEIGHT),
            "instances": (n, WIDTH, HEIGHT),
        }
        for k, shape in expect.items():
            if arrays[k].shape != shape or n < 1:
                shown = shape if n >= 1 else ("N", *shape[1:])
                raise IngestError(
                    f"{p}: '{k}' has shape {arrays[k].shape}, expected {shown} (h5py order of MATLAB 480x640 frames)"
                )
        kinds = {"depths": "f", "rawDepths": "f", "images": "u", "labels": "ui", "instances": "ui"}
        for k, allowed in kinds.items():
            if arrays[k].dtype.kind not in allowed:
                raise IngestError(f"{p}: '{k}' has dtype {arrays[k].dtype}")
        self.n_frames = int(n)
        self.class_names = _ref_strings(f, "names", None, p)
        self.scenes = _ref_strings(f, "scenes", n, p)
        self.scene_types = _ref_strings(f, "sceneTypes", n, p) if "sceneTypes" in f else None
        if any(not s for s in self.scenes):
            raise IngestError(f"{p}: 'scenes' has an empty scene name")
        self._ds = arrays

    def frame(self, i: int) -> RawFrame:
        """Frame `i` (0-based) in image orientation; class indices are checked against 'names'."""
        if not 0 <= i < self.n_frames:
            raise IngestError(f"{self.path}: frame {i} out of range (the file has {self.n_frames})")
        ds = self._ds
        try:
            labels = np.asarray(ds["labels"][i]).T
            instances = np.asarray(ds["instances"][i]).T
            low = int(labels.min())
            if low < 0:
                raise IngestError(
                    f"{self.path}: frame {i} has class index {low} in 'labels'; class indices are 0 (unlabeled) "
                    f"or 1..{len(self.class_names)}"
                )
            if int(instances.min()) < 0 or int(instances.max()) > _MAX_INSTANCE:
                bad = int(instances.min()) if int(instances.min()) < 0 else int(instances.max())
                raise IngestError(
                    f"{self.path}: frame {i} has instance number {bad} in 'instances', outside 0..{_MAX_INSTANCE}"
                )
            top = int(labels.max())
            if top > len(self.class_names):
                raise IngestError(
                    f"{self.path}: frame {i} has class index {top} in 'labels' but 'names' has "
                    f"{len(self.class_names)} entries"
                )
            return RawFrame(
                depth_filled=np.asarray(ds["depths"][i], dtype=np.float32).T,
                depth_raw=np.asarray(ds["rawDepths"][i], dtype=np.float32).T,
                color=np.asarray(ds["images"][i]).transpose(2, 1, 0),
                labels=labels,
                instances=instances,
            )
        except OSError as exc:
            raise IngestError(f"{self.path}: cannot read frame {i} ({exc})") from None

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> LabeledFile:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def read_splits(path: str | Path, n_frames: int) -> dict[str, np.ndarray]:
    """``{"train": ..., "test": ...}`` as sorted 0-based frame indices from the official splits.mat."""
    p = Path(path)
    _require_file(p)
    if h5py.is_hdf5(p):
        raise IngestError(f"{p}: is MATLAB v7.3 (HDF5); the splits file must be MATLAB v5 (splits.mat)")
    if not _head(p).startswith(b"MATLAB"):
        raise IngestError(f"{p}: not a MATLAB .mat file (expected the v5 splits.mat)")
    try:
        mat = scipy.io.loadmat(p)
    except (MatReadError, ValueError, TypeError, OSError, NotImplementedError, IndexError, KeyError) as exc:
        raise IngestError(f"{p}: cannot be read as a MATLAB v5 file ({exc})") from None
    out: dict[str, np.ndarray] = {}
    for name, key in (("train", "trainNdxs"), ("test", "testNdxs")):
        if key not in mat:
            raise IngestError(f"{p}: missing {key!r} (not the NYU splits.mat?)")
        values = np.asarray(mat[key]).ravel()
        if values.dtype.kind not in "uif" or (values.dtype.kind == "f" and not np.all(values == np.round(values))):
            raise IngestError(f"{p}: {key!r} does not hold whole-number frame indices")
        idx = values.astype(np.int64)
        if idx.size and (idx.min() < 1 or idx.max() > n_frames):
            bad = int(idx.min() if idx.min() < 1 else idx.max())
            raise IngestError(f"{p}: {key!r} has index {bad}, outside 1..{n_frames} (1-based, frames in the file)")
        if np.unique(idx).size != idx.size:
            raise IngestError(f"{p}: {key!r} lists a frame twice")
        out[name] = np.sort(idx - 1)
    both = np.intersect1d(out["train"], out["test"])
    if both.size:
        raise IngestError(f"{p}: frame {int(both[0]) + 1} is in both trainNdxs and testNdxs")
    return out


def parse_frames(spec: str | None, n_frames: int, path: str | Path) -> tuple[int, int]:
    """``"a:b"`` (either end may be left out) -> 0-based half-open range within the file."""
    try:
        start, end = parse_range(spec, "--frames")  # the syntax every --frames shares
    except InputError as exc:
        raise IngestError(f"{path}: {exc}") from None
    stop = n_frames if end is None else end
    if not 0 <= start < stop <= n_frames:
        raise IngestError(
            f"{path}: frame range {spec!r} is outside 0:{n_frames} or empty (the file has {n_frames} frames)"
        )
    return start, stop
