"""What the object-store pipeline tests share: running the command line, reading raw objects."""

from __future__ import annotations

from typing import Any

from typer.testing import CliRunner
from zarr.core.buffer import default_buffer_prototype
from zarr.core.sync import sync

from cli.main import app
from depthkit.store import format as fmt
from depthkit.store.location import zarr_store
from tests.s3server import S3Server

__all__ = ["option_pairs", "run_cli", "stored_objects", "with_options"]

_runner = CliRunner()


def run_cli(*args: str) -> str:
    """``depthkit ARGS`` in this process; its output, after checking that it exited 0."""
    result = _runner.invoke(app, list(args))
    assert result.exit_code == 0, f"depthkit {' '.join(args)}\n{result.output}"
    return result.output


def option_pairs(s3: S3Server) -> list[str]:
    """The server's endpoint and credentials as ``--storage-option`` pairs."""
    o = s3.storage_options
    return [
        f"endpoint_url={o['endpoint_url']}",
        f"key={o['key']}",
        f"secret={o['secret']}",
        f"client_kwargs.region_name={o['client_kwargs']['region_name']}",
    ]


def with_options(pairs: list[str]) -> list[str]:
    """``["-S", pair, ...]`` for a command line."""
    return [arg for pair in pairs for arg in ("-S", pair)]


def stored_objects(store: str, options: dict[str, Any], root: str = fmt.SHARDS) -> dict[str, bytes]:
    """Every object under `root` of a store, by key, as stored: chunks and metadata documents."""
    zs = zarr_store(store, read_only=True, storage_options=options)
    prototype = default_buffer_prototype()

    async def collect() -> dict[str, bytes]:
        out: dict[str, bytes] = {}
        async for key in zs.list_prefix(f"{root}/"):
            buf = await zs.get(key, prototype)
            assert buf is not None, key
            out[key] = buf.to_bytes()
        return out

    return sync(collect())
