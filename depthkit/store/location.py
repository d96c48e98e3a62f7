"""Where a store lives: a local folder or an object-store URL, and the zarr store that opens it.

Every command's STORE argument goes through `parse_location`, so ``s3://bucket/run.zarr``
(and any URL fsspec knows: ``gs://``, ``memory://``, ``file://``) works wherever a folder
does. Credentials and endpoint come from the usual places (the environment, ``AWS_*``,
``~/.aws``) plus ``--storage-option key=value`` pairs, which `parse_storage_options` turns
into s3fs-style options (``endpoint_url``, ``key``, ``secret``, ``anon``,
``client_kwargs.region_name``).

Two zarr 3 stores can serve ``s3://``: ``FsspecStore`` over s3fs and ``ObjectStore`` over
obstore. ``bench/remote_read.py`` times the loader's read path over both; `DEFAULT_BACKEND`
is the faster one there. Object stores have no atomic rename, so commits there rely on
`create_exclusive`: a conditional create (``If-None-Match: *``) of which one writer wins.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal
from urllib.parse import urlsplit

from depthkit.errors import InputError, StoreError

if TYPE_CHECKING:  # zarr loads with the first zarr store made: parsing a STORE argument needs none
    from zarr.abc.store import Store as ZarrStore

__all__ = [
    "DEFAULT_BACKEND",
    "Backend",
    "Location",
    "create_exclusive",
    "obstore_config",
    "parse_location",
    "parse_storage_options",
    "remote_error_line",
    "zarr_store",
]

Backend = Literal["obstore", "fsspec"]
# bench/remote_read.py on moto over loopback: obstore reads depth shards 1.3-1.6x faster than s3fs.
DEFAULT_BACKEND: Final[Backend] = "obstore"
_S3_SCHEMES: Final = ("s3", "s3a")
_EXTRA_HINT: Final = "pip install 'depthkit[s3]'"
_NESTED: Final = ("client_kwargs", "config_kwargs", "client_options")  # options that are objects themselves


# -- --storage-option key=value ---------------------------------------------------------
def _typed(text: str) -> Any:
    """The value of one ``key=value`` pair: JSON-ish literals typed, anything else a string."""
    low = text.strip().lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    if low in ("none", "null"):
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    if text[:1] in ("{", "["):
        try:
            return json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"--storage-option value {text!r} is not valid JSON ({exc.msg})") from None
    return text


def parse_storage_options(pairs: Iterable[str], base: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """``["endpoint_url=http://127.0.0.1:9000", "anon=false"]`` -> ``{"endpoint_url": ..., "anon": False}``.

    Values are typed (true/false, none, integers, floats, JSON objects and lists; the rest
    stay strings); a dotted key nests (``client_kwargs.region_name=eu-west-1``), so every
    s3fs option can be given on the command line. Later pairs win.
    """
    out: dict[str, Any] = json.loads(json.dumps(dict(base))) if base else {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or not key or any(not part for part in key.split(".")):
            raise InputError(f"--storage-option {pair!r}: expected key=value, e.g. endpoint_url=http://127.0.0.1:9000")
        *parents, leaf = key.split(".")
        node = out
        for name in parents:
            child = node.setdefault(name, {})
            if not isinstance(child, dict):
                raise InputError(f"--storage-option {pair!r}: {name} is already set to a plain value")
            node = child
        node[leaf] = _typed(value)
    for name in _NESTED:
        if name in out and not isinstance(out[name], dict):
            raise InputError(
                f"--storage-option {name}={out[name]!r}: {name} takes a JSON object "
                f'({name}={{"region_name": "eu-west-1"}}) or dotted keys ({name}.region_name=eu-west-1)'
            )
    return out


# -- the location -----------------------------------------------------------------------
@dataclass(frozen=True)
class Location:
    """A parsed STORE argument: its URL (or local path), protocol and storage options."""

    url: str  # as given for URLs; an absolute path for local stores
    protocol: str  # "file" for local stores, else the URL scheme ("s3", "gs", "memory", ...)
    storage_options: dict[str, Any] = field(default_factory=dict)

    @property
    def is_local(self) -> bool:
        return self.protocol == "file"

    @property
    def local_path(self) -> Path:
        if not self.is_local:
            raise StoreError(f"{self.url}: not a local store")
        return Path(self.url)

    @property
    def is_s3(self) -> bool:
        return self.protocol in _S3_SCHEMES

    def child(self, key: str) -> Location:
        """The location of `key` under this one (e.g. a shard's folder)."""
        key = key.strip("/")
        return Location(f"{self.url.rstrip('/')}/{key}", self.protocol, self.storage_options)

    def __str__(self) -> str:
        return self.url


def parse_location(
    store: str | os.PathLike[str] | Location, storage_options: Mapping[str, Any] | None = None
) -> Location:
    """Read a STORE argument: a path (``file://`` too) or any fsspec URL, plus its options."""
    if isinstance(store, Location):
        if storage_options:
            return Location(store.url, store.protocol, {**store.storage_options, **storage_options})
        return store
    text = os.fspath(store)
    if not text:
        raise InputError("STORE is empty: give a folder or a URL such as s3://bucket/run.zarr")
    options = dict(storage_options or {})
    if "://" not in text:
        return Location(str(Path(text).expanduser().absolute()), "file", options)
    parts = urlsplit(text)
    scheme = parts.scheme.lower()
    if scheme == "file":
        return Location(str(Path(parts.netloc + parts.path).absolute()), "file", options)
    if not scheme.replace("+", "").replace("-", "").isalnum():
        raise InputError(f"{text}: not a path or URL")
    if scheme in _S3_SCHEMES and not parts.netloc:
        raise InputError(f"{text}: no bucket; expected s3://BUCKET/PATH")
    if scheme != "memory":
        import fsspec

        try:
            fsspec.get_filesystem_class(scheme)
        except (ValueError, ImportError) as exc:
            hint = f" ({_EXTRA_HINT})" if scheme in _S3_SCHEMES else ""
            raise InputError(f"{text}: cannot open {scheme}:// stores: {exc}{hint}") from None
    return Location(text.rstrip("/"), scheme, options)


# -- the zarr store -------------------------------------------------------------------------
def obstore_config(options: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """s3fs-style storage options -> obstore's (S3 config, client options).

    The names people know from s3fs and boto (``endpoint_url``, ``key``, ``secret``,
    ``token``, ``anon``, ``client_kwargs.region_name``) are mapped; any other key passes
    through as obstore's own (``region``, ``virtual_hosted_style_request``, ...).
    """
    config: dict[str, Any] = {}
    client: dict[str, Any] = {}
    renames = {
        "endpoint_url": "endpoint",
        "key": "access_key_id",
        "secret": "secret_access_key",
        "token": "session_token",
        "region_name": "region",
        "anon": "skip_signature",
    }
    for key, value in options.items():
        if key in ("client_kwargs", "config_kwargs"):
            for sub, subvalue in dict(value).items():
                if sub in renames:
                    config[renames[sub]] = subvalue
        elif key == "client_options":
            client.update(dict(value))
        elif key in ("use_ssl", "asynchronous", "skip_instance_cache", "use_listings_cache", "default_block_size"):
            continue  # s3fs's own knobs; nothing for obstore
        else:
            config[renames.get(key, key)] = value
    endpoint = str(config.get("endpoint", os.environ.get("AWS_ENDPOINT_URL", os.environ.get("AWS_ENDPOINT", ""))))
    if endpoint.startswith("http://"):
        client.setdefault("allow_http", True)
    return config, client


def _obstore_store(location: Location, read_only: bool) -> ZarrStore:
    import zarr.storage

    try:
        from obstore.store import S3Store, from_url
    except ImportError:
        raise InputError(f"{location}: reading object stores through obstore needs obstore ({_EXTRA_HINT})") from None
    if location.is_s3:
        config, client = obstore_config(location.storage_options)
        parts = urlsplit(location.url)
        kwargs: dict[str, Any] = {"prefix": parts.path.strip("/") or None, "config": config, "client_options": client}
        if not config.get("access_key_id") and not config.get("skip_signature"):
            provider, region = _boto_credentials()  # ~/.aws profiles, SSO, ... as boto reads them
            kwargs["credential_provider"] = provider
            if region and not config.get("region") and not os.environ.get("AWS_REGION"):
                config["region"] = region
        try:
            raw: Any = S3Store(parts.netloc, **{k: v for k, v in kwargs.items() if v is not None})
        except Exception as exc:  # obstore raises its own config errors, with a debug dump after the first line
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise InputError(
                f"{location}: bad --storage-option: {first} (known: endpoint_url, key, secret, token, anon, "
                "client_kwargs.region_name, or obstore's own S3 config names)"
            ) from None
    else:
        try:
            raw = from_url(location.url, **location.storage_options)
        except Exception as exc:
            raise InputError(f"{location}: obstore cannot open it ({exc})") from None
    return zarr.storage.ObjectStore(raw, read_only=read_only)


def _boto_credentials() -> tuple[Any, str | None]:
    """boto3's credential chain and region for obstore, when boto3 is there and finds some.

    obstore reads ``AWS_*`` variables and instance metadata itself, but not ``~/.aws``.
    """
    try:
        import boto3
        from obstore.auth.boto3 import Boto3CredentialProvider
    except ImportError:
        return None, None
    session = boto3.Session()
    if session.get_credentials() is None:
        return None, session.region_name
    return Boto3CredentialProvider(session), session.region_name


def _fsspec_store(location: Location, read_only: bool) -> ZarrStore:
    import zarr.storage

    try:
        return zarr.storage.FsspecStore.from_url(
            location.url, storage_options=dict(location.storage_options) or None, read_only=read_only
        )
    except ImportError as exc:
        raise InputError(f"{location}: {exc} ({_EXTRA_HINT})") from None


def zarr_store(
    location: Location | str | os.PathLike[str],
    *,
    read_only: bool = False,
    backend: Backend | None = None,
    storage_options: Mapping[str, Any] | None = None,
) -> ZarrStore:
    """The zarr 3 store object for `location`: ``LocalStore`` for folders, else `backend`'s.

    ``s3://`` defaults to `DEFAULT_BACKEND`; other URLs use fsspec, which knows the most
    protocols (``backend="obstore"`` asks for obstore, for what it supports: gs, az, http).
    """
    import zarr.storage

    loc = parse_location(location, storage_options)
    if loc.is_local:
        return zarr.storage.LocalStore(loc.local_path, read_only=read_only)
    if loc.protocol == "memory":
        backend = "fsspec"  # fsspec's memory file system is shared within a process; obstore's is per store
    chosen = backend or (DEFAULT_BACKEND if loc.is_s3 else "fsspec")
    if chosen == "obstore":
        return _obstore_store(loc, read_only)
    if chosen == "fsspec":
        return _fsspec_store(loc, read_only)
    raise InputError(f"unknown store backend {chosen!r}: choose obstore or fsspec")


# -- conditional create ---------------------------------------------------------------------
_RETRIES: Final = 5  # S3 answers 409 ConditionalRequestConflict to a create racing another; retry decides


def _exists_error(exc: BaseException) -> bool:
    """Whether `exc` says the object exists (S3's 412 Precondition Failed, as each client raises it)."""
    if isinstance(exc, FileExistsError):
        return True
    return type(exc).__name__ in ("AlreadyExistsError", "PreconditionError")


def _conflict(exc: BaseException) -> bool:
    text = f"{type(exc).__name__} {exc}"
    return "ConditionalRequestConflict" in text or "409" in text


def create_exclusive(target: ZarrStore | Any, key: str, data: bytes) -> bool:
    """Write `data` at `key` only if nothing is there; False when another writer was first.

    `target` is a zarr store (local, memory, fsspec or obstore) or an fsspec file system
    (then `key` is its full path). On S3 it is one PUT with ``If-None-Match: *``, which the
    server decides: of any number of concurrent callers exactly one gets True. Local files
    use ``O_EXCL``. fsspec file systems without a conditional put of their own fall back to
    fsspec's check-then-write, which is not safe against a concurrent writer.
    """
    import zarr.storage

    data = bytes(data)
    if isinstance(target, zarr.storage.LocalStore):
        target._check_writable()
        return _create_local(Path(target.root) / key, data)
    if isinstance(target, zarr.storage.MemoryStore):
        target._check_writable()
        buf = _buffer(data)
        return target._store_dict.setdefault(key, buf) is buf  # one atomic dict operation
    if isinstance(target, zarr.storage.ObjectStore):
        import obstore

        target._check_writable()
        return _retrying(lambda: obstore.put(target.store, key, data, mode="create"))
    if isinstance(target, zarr.storage.FsspecStore):
        target._check_writable()
        return _create_fsspec(target.fs, f"{target.path.rstrip('/')}/{key}", data)
    if hasattr(target, "pipe_file") and hasattr(target, "protocol"):
        return _create_fsspec(target, key, data)
    raise StoreError(f"cannot create objects exclusively in a {type(target).__name__}")


def _retrying(put: Any) -> bool:
    for attempt in range(_RETRIES):
        try:
            put()
        except Exception as exc:
            if _exists_error(exc):
                return False
            if _conflict(exc) and attempt + 1 < _RETRIES:
                time.sleep(0.05 * (attempt + 1))
                continue
            raise
        return True
    return False  # not reached: the last attempt returns or raises


def _buffer(data: bytes) -> Any:
    from zarr.core.buffer import cpu

    return cpu.Buffer.from_bytes(data)


def _create_local(path: Path, data: bytes) -> bool:
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    return True


def _create_fsspec(fs: Any, path: str, data: bytes) -> bool:
    protocols = (fs.protocol,) if isinstance(fs.protocol, str) else tuple(fs.protocol)
    if "file" in protocols or "local" in protocols:
        return _create_local(Path(fs._strip_protocol(path)), data)
    if getattr(fs, "asynchronous", False):  # zarr's own instance lives on zarr's event loop
        from zarr.core.sync import sync

        return _retrying(lambda: sync(fs._pipe_file(path, data, mode="create")))
    return _retrying(lambda: fs.pipe_file(path, data, mode="create"))


# -- object-store failures as one line -----------------------------------------------------
# the libraries between depthkit and an object store; an error from one of them (or an
# OSError whose text carries theirs) is the store's, not a bug of depthkit's
_REMOTE_MODULES: Final = ("obstore", "botocore", "aiobotocore", "aiohttp", "s3fs", "urllib3", "gcsfs", "adlfs")
_NO_CREDENTIALS: Final = (
    "169.254.169.254",  # obstore fell back to the cloud metadata service: nothing else gave credentials
    "NoCredentialsError",
    "Unable to locate credentials",
    "UnauthenticatedError",
    "InvalidAccessKeyId",
    "SignatureDoesNotMatch",
)
_UNREACHABLE: Final = (
    "error sending request",
    "Connection refused",
    "Cannot connect to host",
    "EndpointConnectionError",
    "Could not connect to the endpoint",
    "ConnectTimeout",
    "dns error",
    "ClientConnectorError",
)


def remote_error_line(exc: BaseException, url: str, storage_options: Mapping[str, Any] | None = None) -> str | None:
    """One line for a failure to reach or use the object store at `url`: what went wrong and
    what to fix (the endpoint, the credentials, the bucket). None when `exc` is not such a
    failure, so that everything else keeps its own handling."""
    chain: list[BaseException] = []
    seen: BaseException | None = exc
    while seen is not None and seen not in chain:
        chain.append(seen)
        seen = seen.__cause__ or (None if seen.__suppress_context__ else seen.__context__)
    text = " ".join(f"{type(e).__name__} {e}" for e in chain)
    remote = any(type(e).__module__.split(".")[0] in _REMOTE_MODULES for e in chain)
    if not remote and not (isinstance(exc, OSError) and "://" in text):
        return None
    options = storage_options or {}
    endpoint = str(
        options.get("endpoint_url") or os.environ.get("AWS_ENDPOINT_URL") or "the object store's default endpoint"
    )
    bucket = urlsplit(url).netloc
    if "NoSuchBucket" in text:
        return f"{url}: bucket {bucket!r} does not exist at {endpoint}; create it or correct the URL"
    if any(marker in text for marker in _NO_CREDENTIALS):
        return (
            f"{url}: no valid credentials for {endpoint}; set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY, "
            "an ~/.aws profile, or -S key=... -S secret=... (-S anon=true for a public bucket)"
        )
    if any(marker in text for marker in ("AccessDenied", "PermissionDenied", "403 Forbidden")):
        return f"{url}: access denied at {endpoint}; the credentials lack permission for bucket {bucket!r}"
    if any(marker in text for marker in _UNREACHABLE):
        return f"{url}: cannot reach the object store at {endpoint}; is it running, and is -S endpoint_url right?"
    if not remote:
        return None
    first = next((line.strip() for line in str(exc).splitlines() if line.strip()), type(exc).__name__)
    return f"{url}: the object store at {endpoint} failed: {first}"
