"""Object stores that cannot be used as asked: one line naming the URL and what to fix, exit 2.

Against moto's real S3 server on 127.0.0.1 (tests/s3server.py) and, for an endpoint nobody
serves, a free local port with nothing listening.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from tests.reliability.helpers import error_line
from tests.s3server import REGION, S3Server, running_s3

runner = CliRunner()


@pytest.fixture(scope="module")
def s3() -> Iterator[S3Server]:
    with running_s3() as server:
        yield server


@pytest.fixture(autouse=True)
def no_ambient_credentials(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Only what a case passes with -S: no AWS_* variables, no ~/.aws files."""
    for name in list(os.environ):
        if name.startswith("AWS_"):
            monkeypatch.delenv(name)
    monkeypatch.setenv("AWS_CONFIG_FILE", str(tmp_path / "no-config"))
    monkeypatch.setenv("AWS_SHARED_CREDENTIALS_FILE", str(tmp_path / "no-credentials"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _credentials() -> list[str]:
    return ["-S", "key=testing", "-S", "secret=testing", "-S", f"client_kwargs.region_name={REGION}"]


def _line(args: list[str]) -> str:
    line = error_line(runner.invoke(app, args))
    assert "Debug source" not in line and "Traceback" not in line
    return line


@pytest.mark.parametrize("command", ["info", "init"])
def test_unreachable_endpoint(s3: S3Server, command: str) -> None:
    url, endpoint = s3.fresh(), f"http://127.0.0.1:{_free_port()}"
    line = _line([command, url, "-S", f"endpoint_url={endpoint}", *_credentials()])
    assert url in line and endpoint in line and "cannot reach" in line and "endpoint_url" in line, line


@pytest.mark.parametrize("command", ["info", "init"])
def test_missing_credentials(s3: S3Server, command: str) -> None:
    url = s3.fresh()
    line = _line([command, url, "-S", f"endpoint_url={s3.endpoint}", "-S", f"client_kwargs.region_name={REGION}"])
    assert url in line and "no valid credentials" in line and "AWS_ACCESS_KEY_ID" in line, line


def test_client_kwargs_that_is_not_an_object(s3: S3Server) -> None:
    args = ["info", s3.fresh(), "-S", f"endpoint_url={s3.endpoint}", *_credentials(), "-S", "client_kwargs=notjson{"]
    line = _line(args)
    assert "client_kwargs" in line and "JSON object" in line and "client_kwargs.region_name=" in line, line


def test_missing_bucket_on_ingest(s3: S3Server) -> None:
    url = "s3://no-such-bucket/run.zarr"
    args = ["ingest", "sim", url, "-S", f"endpoint_url={s3.endpoint}", *_credentials(), "--frames-per-world", "1"]
    line = _line(args)
    assert url in line and "'no-such-bucket' does not exist" in line and s3.endpoint in line, line


def test_unknown_storage_option(s3: S3Server) -> None:
    url = s3.fresh()
    line = _line(["info", url, "-S", f"endpoint_url={s3.endpoint}", *_credentials(), "-S", "bogus_key=1"])
    assert url in line and "'bogus_key'" in line and "--storage-option" in line, line
