"""Collision episodes, datapoints and a CPN run through the command line on a bucket of moto's
S3 server and on a local folder, with the same seeds: the same episode shards, byte for
byte, the same datapoints, the same CPN."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from depthkit.episodes.build import FIELDS, datapoint_names, load_datapoints
from depthkit.models.checkpoint import load_checkpoint
from depthkit.store import format as fmt
from depthkit.store import open_store
from tests.remote.helpers import option_pairs, run_cli, stored_objects, with_options
from tests.s3server import S3Server


@pytest.fixture(autouse=True)
def quiet(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("DEPTHKIT_QUIET", "1")
    torch.set_num_threads(1)


def _episodes(store: str, options: list[str], out: Path) -> None:
    s = with_options(options)
    collect = ["--episodes", "2", "--per-world", "2", "--timeout", "4", "--horizon", "3", "--seed", "5"]
    run_cli("episodes", "collect", store, *collect, *s)
    run_cli("episodes", "build", store, *s)
    run_cli("episodes", "build", store, "--flip", *s)  # over the set just built
    run_cli("train", "cpn", store, "--blind", "--out", str(out), "--epochs", "1", "--batch", "8", *s)


def test_episodes_datapoints_and_cpn_on_a_bucket(s3: S3Server, tmp_path: Path) -> None:
    url = s3.fresh("episodes")
    _episodes(url, option_pairs(s3), tmp_path / "remote")
    local = str(tmp_path / "local.zarr")
    _episodes(local, [], tmp_path / "local")
    options: dict[str, Any] = s3.storage_options

    remote_objects, local_objects = stored_objects(url, options, fmt.EPISODES), stored_objects(local, {}, fmt.EPISODES)
    assert sorted(remote_objects) == sorted(local_objects) and remote_objects
    for key, data in local_objects.items():
        if not key.endswith("zarr.json"):
            assert remote_objects[key] == data, key

    remote, here = open_store(url, storage_options=options), open_store(local)
    assert datapoint_names(remote) == datapoint_names(here) == ["default"]
    (got, got_attrs), (want, want_attrs) = load_datapoints(remote), load_datapoints(here)
    assert got_attrs["flip"] is True and got_attrs["complete"] is True and len(want) > 0
    assert {k: v for k, v in got_attrs.items() if k != "created"} == {
        k: v for k, v in want_attrs.items() if k != "created"
    }
    for name in FIELDS:
        assert np.array_equal(getattr(got, name), getattr(want, name)), name
    leases = [k for k in stored_objects(url, options, fmt.STAGING) if k.startswith(f"{fmt.STAGING}/{fmt.DATAPOINTS}.")]
    assert not leases, "a datapoint set's lease was left behind"

    a = load_checkpoint(tmp_path / "remote" / "last.pt", kind="cpn")
    b = load_checkpoint(tmp_path / "local" / "last.pt", kind="cpn")
    assert "storage_options" not in a["config"] and a["config"]["store"] == url
    for name, tensor in b["model"].items():
        assert torch.equal(a["model"][name], tensor), name
