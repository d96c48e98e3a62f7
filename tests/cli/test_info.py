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


def test_info_of_an_episodes_store_shows_episodes_datapoints_and_latents(tmp_path: Path) -> None:
    import json
    import subprocess
    import sys

    import numpy as np

    from depthkit.episodes.build import build_datapoints
    from depthkit.models.latents import EPISODE_LATENT_ARRAYS, write_latents
    from depthkit.store import create_store
    from depthkit.store import format as fmt
    from tests.episodes.helpers import write_episodes

    path = tmp_path / "e.zarr"
    store = create_store(path, height=12, width=16)
    rng = np.random.default_rng(0)
    write_episodes(store, 0, [5, 4, 3], horizon=2, rng=rng)
    write_episodes(store, 1, [6], horizon=2, rng=rng)
    n_dp = len(build_datapoints(open_store(path, "a"), name="default"))
    first = open_store(path).shard_ids(fmt.EPISODES)[0]
    mu = rng.normal(size=(12, 8)).astype(np.float32)
    write_latents(open_store(path, "a"), first, dict.fromkeys(EPISODE_LATENT_ARRAYS, mu), {}, root=fmt.EPISODES)

    r = runner.invoke(app, ["info", str(path)])
    assert r.exit_code == 0, r.output
    assert "2 episode shards, 4 episodes, 18 steps, latents in 1 of 2 shards" in r.output, r.output
    assert f"datapoint set 'default': {n_dp} datapoints" in r.output and n_dp > 0, r.output
    assert "0 shards" not in r.output and "no frames stored yet" not in r.output, r.output
    # read from the metadata files alone, as for frame shards
    driver = (
        "import sys\nfrom cli.main import app\n"
        "try:\n    app(['info', sys.argv[1], '--json'])\nexcept SystemExit as exc:\n    assert not exc.code\n"
        "print(' '.join(m for m in ('zarr', 'numpy', 'torch') if m in sys.modules), file=sys.stderr)"
    )
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", driver, str(path)], cwd=root, capture_output=True, text=True)
    assert out.returncode == 0 and out.stderr.split() == [], out.stderr
    summary = json.loads(out.stdout)
    assert summary["episodes"] == {"shards": 2, "episodes": 4, "steps": 18, "with_latents": 1}
    assert summary["datapoint_sets"] == {"default": n_dp} and summary["compression_ratio"] is not None
