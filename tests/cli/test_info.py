from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from cli.main import app
from depthkit.ingest.ros import ingest_recording
from depthkit.samples.ros import write_recording
from depthkit.store import open_store
from tests.ingest.ros.helpers import K, as_units, depth_metres, small_store

runner = CliRunner()


def test_info_says_what_is_true_of_an_empty_and_a_filled_store(tmp_path: Path) -> None:
    store = tmp_path / "s.zarr"
    small_store(store)
    r = runner.invoke(app, ["info", str(store)])
    assert r.exit_code == 0 and "None" not in r.output and "no frames stored yet" in r.output, r.output
    ingest_recording(
        open_store(store, "a"), write_recording(tmp_path / "r.bag", as_units(depth_metres(2), 0.001), intrinsics=K)
    )
    r = runner.invoke(app, ["info", str(store)])
    assert r.exit_code == 0 and "compression x" in r.output and "None" not in r.output, r.output
