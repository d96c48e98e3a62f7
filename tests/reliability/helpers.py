"""Inputs a hostile user would try, and the checks every one of them must pass."""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any

import pytest
import torch
from typer.testing import Result

from cli.main import app
from depthkit.models.checkpoint import save_checkpoint
from depthkit.models.cpn import CPN, CPNConfig
from depthkit.models.sevae import SeVAE
from depthkit.store import format as fmt
from depthkit.train import SeVAEConfig

MODEL_SIZE = (135, 240)  # the smallest seVAE input the tests' 270x480 stores feed


def error_line(r: Result) -> str:
    """The one line a user error prints (asserting that it is one line, exit 2, no traceback)."""
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert r.exit_code == 2, r.output
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    assert "Traceback" not in r.output
    return lines[0]


def sevae_checkpoint(
    path: Path, *, size: str = "135x240", weights_size: tuple[int, int] = MODEL_SIZE, grids: str = "paper"
) -> Path:
    """An untrained seVAE checkpoint, as `train sevae` writes it (`grids`: its weights' network)."""
    torch.manual_seed(0)
    config = SeVAEConfig(store="unused.zarr", out=str(path.parent), size=size).to_json()
    model = SeVAE(*weights_size, grids=grids)
    return save_checkpoint(path, {"epoch": 0, "config": config, "model": model.state_dict()})


def cpn_checkpoint(path: Path, **state: Any) -> Path:
    torch.manual_seed(0)
    base = {"epoch": 0, "model_config": CPNConfig().to_dict(), "model": CPN(CPNConfig()).state_dict()}
    return save_checkpoint(path, base | state, kind="cpn")


def shard_digests(store: Path, root: str = fmt.SHARDS) -> dict[str, str]:
    """Per committed shard, a hash of its files with the creation time left out.

    Equal digests: the same frames, labels and attributes; two ingests of one recording agree.
    """
    out: dict[str, str] = {}
    base = store / root
    if not base.is_dir():
        return out
    for shard in sorted(p for p in base.iterdir() if p.is_dir()):
        h = hashlib.sha256()
        for p in sorted(shard.rglob("*")):
            if not p.is_file():
                continue
            h.update(str(p.relative_to(shard)).encode())
            if p.name == "zarr.json":
                meta = json.loads(p.read_text())
                meta.get("attributes", {}).get(fmt.ATTRS_KEY, {}).pop("created", None)
                h.update(json.dumps(meta, sort_keys=True).encode())
            else:
                h.update(p.read_bytes())
        out[shard.name] = h.hexdigest()
    return out


def _run(*cmd: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, check=False)


@contextmanager
def read_only(path: Path) -> Iterator[None]:
    """`path` read-only for this process: a read-only bind mount as root, else no write bits."""
    if os.geteuid() != 0:
        modes = {p: p.stat().st_mode for p in [path, *path.rglob("*")]}
        for p, mode in modes.items():
            p.chmod(mode & ~0o222)
        try:
            yield
        finally:
            for p, mode in modes.items():
                p.chmod(mode)
        return
    r = _run("mount", "--bind", str(path), str(path))
    if r.returncode != 0:
        pytest.skip(f"a read-only store needs a bind mount, which failed: {r.stderr.strip()}")
    try:
        r = _run("mount", "-o", "remount,bind,ro", str(path))
        if r.returncode != 0:
            pytest.skip(f"remounting {path} read-only failed: {r.stderr.strip()}")
        yield
    finally:
        _run("umount", "-l", str(path))


@contextmanager
def small_disk(path: Path, size: str) -> Iterator[Path]:
    """A tmpfs of `size` at `path` (root only; skips otherwise): a disk that fills up for real."""
    path.mkdir(parents=True, exist_ok=True)
    r = _run("mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path))
    if r.returncode != 0:
        pytest.skip(f"a full disk needs a small tmpfs (mount -t tmpfs), which failed: {r.stderr.strip()}")
    try:
        yield path
    finally:
        _run("umount", "-l", str(path))


def _run_command(args: list[str], log: str) -> None:
    """The child: its own process group, quiet, the CLI in-process, its exit code as ours."""
    os.setpgid(0, 0)
    out = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(out, 1)
    os.dup2(out, 2)
    # not pytest's capture: a file the child keeps until os._exit, so no context manager
    sys.stdout = sys.stderr = open(out, "w", buffering=1, closefd=False)  # noqa: SIM115
    os.environ["DEPTHKIT_QUIET"] = "1"
    code = 1
    try:
        result = app(args, standalone_mode=False)
        code = result if isinstance(result, int) else 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException as exc:
        print(f"{type(exc).__name__}: {exc}")
        code = 1
    finally:
        sys.stdout.flush()
        os._exit(code)


def start_command(args: list[str], log: str | Path = os.devnull) -> BaseProcess:
    """``depthkit ARGS`` in a child process, output to `log`.

    The child comes from a forkserver, not a fork of this process: a plain fork of a test
    process in which torch's thread pool already ran can deadlock in the child.
    """
    proc = mp.get_context("forkserver").Process(target=_run_command, args=(args, str(log)))
    proc.start()
    return proc


def run_killed(args: list[str], after_s: float | None) -> int | None:
    """Run `args` in a fork; kill its process group after `after_s` s (None: let it finish).

    Returns its exit code, or None when it was killed before it ended.
    """
    proc = start_command(args)
    assert proc.pid is not None
    if after_s is None:
        proc.join(timeout=300)
        return proc.exitcode
    proc.join(timeout=after_s)
    killed = proc.exitcode is None
    if killed:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:  # not yet its own group leader, or just ended
            try:
                os.kill(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                killed = False
    proc.join(timeout=60)
    return None if killed else proc.exitcode
