"""The files users name (``export OUT``, ``preview OUT``, ``view --out``, ...): written whole, and
only where a regular file is or nothing is yet.

A device, a fifo or a socket at that path is refused with one line before anything is
written: writing there would block, vanish, fill a disk or, with a rename, replace the
device node itself. A symlink is written through: the file it points to is replaced and
the link stays. Every file is built under a temporary name in its target's folder and
moved over the target with one ``os.replace``, so a reader sees the old file or the new
one; on any failure only that temporary file goes, never the target or a link to it.
"""

from __future__ import annotations

import os
import shutil
import stat
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from depthkit.errors import InputError

__all__ = ["output_target", "replacing_file", "replacing_folder", "write_file"]

_KINDS = (
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a fifo (named pipe)"),
    (stat.S_ISSOCK, "a socket"),
)


def _kind(mode: int) -> str | None:
    return next((name for test, name in _KINDS if test(mode)), None)


def output_target(path: str | os.PathLike[str], *, folder: bool = False) -> Path:
    """The path a write to `path` lands on: `path`, or the file a symlink there points to.

    Refused with an `InputError` unless it is a regular file (with `folder`: a folder) or
    nothing yet.
    """
    given = Path(path)
    target = Path(os.path.realpath(given)) if given.is_symlink() else given
    shown = f"{given} (a link to {target})" if target != given else str(given)
    try:
        mode = os.stat(target).st_mode
    except FileNotFoundError:
        return target  # nothing there yet (its folder is the writer's to make)
    except NotADirectoryError:
        return target  # a file where a folder belongs: the writer's OS error names it
    kind = _kind(mode)
    if kind is not None:
        raise InputError(f"{shown}: is {kind}, not a regular file; depthkit writes only regular files")
    if stat.S_ISDIR(mode) and not folder:
        raise InputError(f"{shown}: is a folder, not a file")
    if not stat.S_ISDIR(mode) and folder:
        raise InputError(f"{shown}: is a file, where a folder is written")
    return target


def _temporary(target: Path) -> Path:
    """A fresh name beside `target`, hidden, ending as `target` does (writers pick formats by it)."""
    return target.with_name(f".{target.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.partial{target.suffix}")


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


@contextmanager
def _named(path: str | os.PathLike[str], tmp: Path) -> Iterator[None]:
    """An OS error writing the temporary file (a full disk) as one about `path`, in one line.

    Libraries word them their own way (HDF5: several lines naming the temporary file);
    one that names another file (an input) is left as it is.
    """
    try:
        yield
    except OSError as exc:
        if exc.errno is None or (exc.filename is not None and not os.fsdecode(exc.filename).startswith(str(tmp))):
            raise
        raise OSError(exc.errno, os.strerror(exc.errno), os.fspath(path)) from None


@contextmanager
def replacing_file(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path to write the file into; when the block ends it replaces `path`'s target.

    An error in the block (a full disk, say) removes the temporary file and leaves the
    target as it was.
    """
    target = output_target(path)
    tmp = _temporary(target)
    try:
        with _named(path, tmp):
            yield tmp
        output_target(path)  # still a file or nothing: not swapped for a device meanwhile
        os.replace(tmp, target)
    except BaseException:
        _remove(tmp)
        raise


@contextmanager
def replacing_folder(path: str | os.PathLike[str]) -> Iterator[Path]:
    """As `replacing_file`, for an output that is a folder (a zarr export).

    A folder cannot be renamed over one that holds files: the old one is moved aside
    first and put back if the new one cannot take its place.
    """
    target = output_target(path, folder=True)
    tmp = _temporary(target)
    try:
        with _named(path, tmp):
            yield tmp
        output_target(path, folder=True)
        old = None
        if target.exists():
            old = _temporary(target)
            os.rename(target, old)
        try:
            os.rename(tmp, target)
        except BaseException:
            if old is not None:
                os.rename(old, target)
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        _remove(tmp)
        raise


def write_file(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write `data` as the file `path` (see `replacing_file`); the path written."""
    with replacing_file(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)
