"""Heartbeats: how `depthkit gc` tells a writer at work from a dead one.

Age alone cannot: a long ingest outlives any ``--older-than``. So every writer holds a
heartbeat for what it builds (a staging folder, a claimed shard, a rewrite lease): a small
object ``.staging/<held>.<token>.alive``, made before the thing it holds, that one
background thread per process renews every `BEAT_EVERY_S`. `gc` removes only what no
fresh heartbeat holds (fresh: renewed within `TTL_S`, by a process still running where it
runs on the same host), and it takes a stale heartbeat before it removes what that held.
A writer renews its heartbeat once more just before it commits; if it was taken meanwhile
(the writer was frozen for longer than `TTL_S`), it fails with a `StagingLostError`
instead of committing what gc may have removed part of.

Renewing never creates a heartbeat: locally it touches the existing file, on an object
store it is a PUT conditional on the ETag of the last one (``If-Match``), and gc takes one
by a conditional PUT too, so of a renewal and a take exactly one wins. Stores without
conditional writes (fsspec's memory store, ...) check, then write.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from depthkit.errors import StagingLostError
from depthkit.store import format as fmt
from depthkit.store.location import create_exclusive
from depthkit.store.parking import HEARTBEAT, process_alive

if TYPE_CHECKING:
    from depthkit.store.store import Store

__all__ = [
    "BEAT_EVERY_S",
    "SUFFIX",
    "TTL_S",
    "Beat",
    "Heartbeat",
    "delete_heartbeat",
    "scan_heartbeats",
    "start_heartbeat",
    "take_heartbeat",
]

SUFFIX: Final = HEARTBEAT
TTL_S: Final = 60.0  # a heartbeat renewed longer ago than this belongs to a dead or frozen writer
BEAT_EVERY_S: Final = 5.0


_Found = tuple[str, dict[str, Any], float, "str | None"]  # key, contents, last beat, ETag


class _Lost(Exception):
    """The heartbeat is gone or no longer this writer's."""


def _doc(raw: bytes) -> dict[str, Any]:
    try:
        doc = json.loads(raw)
    except ValueError:
        return {}
    return doc if isinstance(doc, dict) else {}


# -- where heartbeats live ------------------------------------------------------------------
class _Files:
    """Heartbeats as files of a local store; a renewal is a touch, so the file's mtime is the beat."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def create(self, key: str, data: bytes) -> str | None:
        path = self.root / key
        path.parent.mkdir(exist_ok=True)
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            raise _Lost(key) from None
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
        except BaseException:  # a full disk: the empty file is this writer's to remove
            path.unlink(missing_ok=True)
            raise
        return None

    def renew(self, key: str, token: str, data: bytes, etag: str | None) -> str | None:
        try:
            if _doc((self.root / key).read_bytes()).get("token") != token:
                raise _Lost(key)
            os.utime(self.root / key)  # never creates: a taken heartbeat stays taken
        except FileNotFoundError:
            raise _Lost(key) from None
        return None

    def scan(self) -> list[_Found]:
        folder = self.root / fmt.STAGING
        out: list[_Found] = []
        for path in sorted(folder.glob(f"*{SUFFIX}")) if folder.is_dir() else []:
            try:
                mtime = path.stat().st_mtime
                out.append((f"{fmt.STAGING}/{path.name}", _doc(path.read_bytes()), mtime, None))
            except FileNotFoundError:
                continue  # released meanwhile
        return out

    def take(self, key: str, etag: str | None) -> bool:
        try:
            os.unlink(self.root / key)
        except FileNotFoundError:
            return False
        return True

    def delete(self, key: str) -> None:
        (self.root / key).unlink(missing_ok=True)


class _Objects:
    """Heartbeats as objects of an obstore-backed store: every write conditional on an ETag."""

    def __init__(self, raw: Any) -> None:
        self.raw = raw

    def _put(self, key: str, data: bytes, mode: Any) -> str | None:
        import obstore

        try:
            result = obstore.put(self.raw, key, data, mode=mode)
        except (obstore.exceptions.PreconditionError, obstore.exceptions.AlreadyExistsError):
            raise _Lost(key) from None
        except (FileNotFoundError, obstore.exceptions.NotFoundError):  # obstore raises the first
            raise _Lost(key) from None
        return result.get("e_tag") if isinstance(result, dict) else None

    def create(self, key: str, data: bytes) -> str | None:
        return self._put(key, data, "create")

    def renew(self, key: str, token: str, data: bytes, etag: str | None) -> str | None:
        return self._put(key, data, {"e_tag": etag} if etag else "overwrite")

    def scan(self) -> list[_Found]:
        import obstore

        listed = obstore.list_with_delimiter(self.raw, f"{fmt.STAGING}/")
        out: list[_Found] = []
        for meta in listed["objects"]:
            key = str(meta["path"])
            if not key.endswith(SUFFIX):
                continue
            try:
                got = obstore.get(self.raw, key)
            except (FileNotFoundError, obstore.exceptions.NotFoundError):
                continue  # released meanwhile
            doc = _doc(bytes(got.bytes()))
            out.append((key, doc, float(doc.get("beat_at", 0.0)), got.meta.get("e_tag")))
        return out

    def take(self, key: str, etag: str | None) -> bool:
        try:
            self._put(key, json.dumps({"taken": time.time()}).encode(), {"e_tag": etag} if etag else "overwrite")
        except _Lost:
            return False
        return True

    def delete(self, key: str) -> None:
        import obstore

        obstore.delete(self.raw, key)


class _Keys:
    """Heartbeats in any other zarr store (fsspec, memory): check, then write."""

    def __init__(self, zs: Any) -> None:
        self.zs = zs

    def _get(self, key: str) -> bytes | None:
        from zarr.core.buffer import default_buffer_prototype
        from zarr.core.sync import sync

        buf = sync(self.zs.get(key, prototype=default_buffer_prototype()))
        return None if buf is None else bytes(buf.to_bytes())

    def _set(self, key: str, data: bytes) -> None:
        from zarr.core.buffer import cpu
        from zarr.core.sync import sync

        sync(self.zs.set(key, cpu.Buffer.from_bytes(data)))

    def create(self, key: str, data: bytes) -> str | None:
        if not create_exclusive(self.zs, key, data):
            raise _Lost(key)
        return None

    def renew(self, key: str, token: str, data: bytes, etag: str | None) -> str | None:
        raw = self._get(key)
        if raw is None or _doc(raw).get("token") != token:
            raise _Lost(key)
        self._set(key, data)
        return None

    def scan(self) -> list[_Found]:
        from zarr.core.sync import sync

        async def names() -> list[str]:
            return [n async for n in self.zs.list_dir(f"{fmt.STAGING}/")]

        out: list[_Found] = []
        for name in sorted(sync(names())):
            raw = self._get(f"{fmt.STAGING}/{name}") if name.endswith(SUFFIX) else None
            if raw is not None:
                doc = _doc(raw)
                out.append((f"{fmt.STAGING}/{name}", doc, float(doc.get("beat_at", 0.0)), None))
        return out

    def take(self, key: str, etag: str | None) -> bool:
        if self._get(key) is None:
            return False
        self._set(key, json.dumps({"taken": time.time()}).encode())
        return True

    def delete(self, key: str) -> None:
        from zarr.core.sync import sync

        sync(self.zs.delete(key))


_Backend = _Files | _Objects | _Keys


def _backend(store: Store) -> _Backend:
    import zarr.storage

    if store.is_local:
        return _Files(store.local_path)
    zs = store.group.store
    return _Objects(zs.store) if isinstance(zs, zarr.storage.ObjectStore) else _Keys(zs)


# -- what gc sees ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Beat:
    """One heartbeat as found in a store."""

    key: str
    held: str  # the store path it holds: .staging/<folder>, shards/<id>, .staging/<root>.<id>.rewrite
    host: str
    pid: int
    beat_at: float  # when it was last renewed (seconds since the epoch); 0: taken or unreadable
    etag: str | None

    def fresh(self, now: float | None = None) -> bool:
        """Renewed within `TTL_S`, and not by a process of this host that is gone."""
        if (now if now is not None else time.time()) - self.beat_at > TTL_S:
            return False
        return not (self.host == socket.gethostname() and self.pid > 0 and not process_alive(self.pid))


def scan_heartbeats(store: Store) -> list[Beat]:
    """Every heartbeat in `store` now."""
    out = []
    for key, doc, beat_at, etag in _backend(store).scan():
        held = doc.get("held")
        pid = doc.get("pid")
        out.append(
            Beat(
                key,
                held if isinstance(held, str) else "",
                str(doc.get("host", "")),
                pid if isinstance(pid, int) else 0,
                beat_at if "token" in doc else 0.0,
                etag,
            )
        )
    return out


def take_heartbeat(store: Store, beat: Beat) -> bool:
    """Take a stale heartbeat from its writer (gc, before it removes what the heartbeat held).

    False when the writer renewed it meanwhile or released it: it is not to be removed.
    """
    return _backend(store).take(beat.key, beat.etag)


def delete_heartbeat(store: Store, key: str) -> None:
    _backend(store).delete(key)


# -- what a writer holds --------------------------------------------------------------------
class Heartbeat:
    """A writer's heartbeat for `held`; renewed in the background until `release`."""

    def __init__(self, backend: _Backend, held: str, purpose: str) -> None:
        self.held = held
        self.token = uuid.uuid4().hex[:16]
        name = held.removeprefix(f"{fmt.STAGING}/").replace("/", "~")
        self.key = f"{fmt.STAGING}/{name}.{self.token}{SUFFIX}"
        self._backend = backend
        self._info = {
            "held": held,
            "token": self.token,
            "purpose": purpose,
            "host": socket.gethostname(),
            "pid": os.getpid(),
        }
        self._lock = threading.Lock()
        self.lost = False
        self._etag = backend.create(self.key, self._data())

    def _data(self) -> bytes:
        return json.dumps({**self._info, "beat_at": time.time()}).encode()

    def beat(self) -> bool:
        """Renew it; False (and from then on `lost`) when it was taken."""
        with self._lock:
            if self.lost:
                return False
            try:
                self._etag = self._backend.renew(self.key, self.token, self._data(), self._etag)
            except _Lost:
                self.lost = True
            return not self.lost

    def verify(self, what: str) -> None:
        """Renew it now, or raise `StagingLostError` naming `what` if it was taken."""
        if not self.beat():
            raise StagingLostError(
                f"{what}: its staging was removed while it was written (by 'depthkit gc' after this writer "
                f"did not renew its heartbeat for {TTL_S:.0f} s); nothing was committed"
            )

    def release(self) -> None:
        """Stop renewing and delete it (after a commit, or after the staging was discarded)."""
        _unregister(self)
        with self._lock:
            if not self.lost:
                self.lost = True
                with contextlib.suppress(FileNotFoundError, KeyError):
                    self._backend.delete(self.key)

    def abandon(self) -> None:
        """Stop renewing and leave it to go stale: what a killed writer leaves."""
        _unregister(self)

    def orphaned(self) -> bool:
        """A local staging folder that was removed without releasing its heartbeat."""
        backend = self._backend
        return (
            isinstance(backend, _Files)
            and self.held.startswith(f"{fmt.STAGING}/")
            and not (backend.root / self.held).exists()
        )


def start_heartbeat(store: Store, held: str, purpose: str) -> Heartbeat:
    """Create the heartbeat for `held` and renew it in the background until it is released."""
    heartbeat = Heartbeat(_backend(store), held, purpose)
    _register(heartbeat)
    return heartbeat


# -- the one renewing thread of a process -----------------------------------------------------
_held: dict[int, Heartbeat] = {}
_lock = threading.Lock()
_thread: threading.Thread | None = None
_thread_pid = 0


def _register(heartbeat: Heartbeat) -> None:
    global _thread, _thread_pid
    with _lock:
        _held[id(heartbeat)] = heartbeat
        if _thread is None or _thread_pid != os.getpid():  # a fork has no thread of its parent
            _thread = threading.Thread(target=_renew_all, name="depthkit-heartbeat", daemon=True)
            _thread_pid = os.getpid()
            _thread.start()


def _unregister(heartbeat: Heartbeat) -> None:
    with _lock:
        _held.pop(id(heartbeat), None)


def _renew_all() -> None:
    global _thread
    seen_missing: set[int] = set()
    while True:
        time.sleep(BEAT_EVERY_S)
        with _lock:
            if not _held:
                _thread = None
                return
            held = list(_held.values())
        for heartbeat in held:
            if heartbeat.orphaned():
                if id(heartbeat) in seen_missing:  # gone for a whole period: its writer dropped it
                    heartbeat.release()
                    seen_missing.discard(id(heartbeat))
                    continue
                seen_missing.add(id(heartbeat))
            else:
                seen_missing.discard(id(heartbeat))
            try:
                heartbeat.beat()
            except Exception:  # a full disk or a network error now: the next period tries again
                continue
