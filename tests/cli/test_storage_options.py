"""Every command that takes STORE takes ``--storage-option/-S`` too, parsed the one way."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer
from typer.testing import CliRunner

from cli.main import app

runner = CliRunner()


def _commands(group: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(``"train sevae"``, command) for every command under `group` (typer's own click types)."""
    for name, command in sorted(group.commands.items()):
        if hasattr(command, "commands"):
            yield from _commands(command, f"{prefix}{name} ")
        else:
            yield f"{prefix}{name}", command


# commands that take STORE but read only local folders (none today: `migrate` takes URLs too)
LOCAL_ONLY: set[str] = set()


def test_every_command_with_a_store_takes_storage_options() -> None:
    with_store = []
    for path, command in _commands(typer.main.get_group(app)):
        if not any(p.param_type_name == "argument" and p.name == "store" for p in command.params):
            continue
        if path in LOCAL_ONLY:
            continue
        with_store.append(path)
        options = [p for p in command.params if p.param_type_name == "option" and p.name == "storage_option"]
        assert options, f"depthkit {path} takes STORE but not --storage-option"
        assert set(options[0].opts) == {"--storage-option", "-S"} and options[0].multiple, path
    issue = {"init", "info", "preview", "split", "export", "encode", "train sevae", "train cpn"}
    issue |= {"ingest sim", "ingest realsense", "ingest nyu", "label auto", "label export", "label import"}
    issue |= {"episodes collect", "episodes build"}
    assert issue <= set(with_store)


def test_a_malformed_pair_is_a_usage_error(tmp_path: Path) -> None:
    store = str(tmp_path / "s.zarr")
    for pair in ("endpoint_url", "=x", "config_kwargs={broken"):
        r = runner.invoke(app, ["init", store, "-S", pair])
        assert r.exit_code == 2 and "--storage-option" in r.output and "Traceback" not in r.output, r.output
    assert not Path(store).exists()


def test_migrate_of_an_unreachable_store_is_one_line() -> None:
    import socket

    with socket.socket() as sock:  # a free port on loopback with nothing listening
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    r = runner.invoke(app, ["migrate", "s3://bucket/old.zarr", "-S", f"endpoint_url=http://127.0.0.1:{port}"])
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert r.exit_code == 2 and len(lines) == 1 and "s3://bucket/old.zarr" in lines[0], r.output


def test_pairs_given_for_a_local_store_do_no_harm(tmp_path: Path) -> None:
    store = str(tmp_path / "s.zarr")
    r = runner.invoke(app, ["init", store, "--height", "54", "--width", "96", "-S", "anon=true"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["info", store, "--json", "--storage-option", "client_kwargs.region_name=eu-west-1"])
    assert r.exit_code == 0 and '"height": 54' in r.output, r.output
