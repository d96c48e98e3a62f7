from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from depthkit.navigation.evaluate import Method, NavJob, _run_job, evaluate_nav, start_state
from depthkit.navigation.run import NavConfig
from depthkit.sim.poses import camera_matrix
from depthkit.sim.render import Renderer
from depthkit.sim.world import generate_world, preset_config
from depthkit.vehicle.camera import camera_intrinsics
from depthkit.view import read_rrd
from depthkit.view.errors import ViewError
from depthkit.view.flight import merge_recordings, part_path, parts_folder, score_colors

W, H = 64, 36


def test_every_run_and_decision_reads_back_from_one_file(tmp_path: Path) -> None:
    """Runs as `evaluate_nav` flies them (`_run_job`, each into its part), merged into one file."""
    cfg = NavConfig(distance_m=4.0, speed=1.5)
    rrd = tmp_path / "run.rrd"
    parts = parts_folder(rrd)
    jobs = [
        NavJob(
            "sparse", r, 0, Method("oracle", "oracle"), cfg, W, H, 10.0, False, part_path(parts, "oracle", "sparse", r)
        )
        for r in range(2)
    ]
    rows = [_run_job(j) for j in jobs]
    merge_recordings([j.rrd for j in jobs if j.rrd is not None], rrd)
    assert rrd.is_file() and not parts.exists()
    t = read_rrd(rrd, "decision")
    for row in rows:
        ent = f"/flights/oracle/sparse/run{row['run']:03d}"
        for part in ("library", "vehicle", "camera", "camera/depth", "path"):
            assert f"{ent}/{part}" in t.entities()
        assert any(e.startswith(f"{ent}/world/") for e in t.entities())
        assert t.rows(f"{ent}/vehicle", "Points3D:positions") == list(range(row["decisions"]))
        k = t.rows(f"{ent}/library", "LineStrips3D:strips").index(0)
        strips = t.table.column(f"{ent}/library:LineStrips3D:strips")[k].as_py()
        assert len(strips) == 256  # the whole library, every decision
        lengths = [np.linalg.norm(np.subtract(s[1], s[0])) for s in strips]
        np.testing.assert_allclose(lengths, 1.5 * 15 / 3, rtol=1e-5)  # speed x horizon x 1/3 s
        chosen = t.table.column(f"{ent}/chosen:LineStrips3D:strips")[k].as_py()[0]
        assert chosen in strips
        path = t.table.column(f"{ent}/path:LineStrips3D:strips").to_pylist()[0][0]
        np.testing.assert_allclose(path, row["trajectory"], rtol=1e-6)
    # the first depth image is what the camera saw at the start
    world = generate_world(preset_config("sparse", seed=0 * 1000 + 0))
    start = start_state(world, cfg, np.random.default_rng([0, 0]))
    intr = camera_intrinsics(W, H)
    renderer = Renderer(W, H, intr, 10.0)
    try:
        depth, _ = renderer.render(world, camera_matrix(start.position, start.yaw, start.pitch, start.roll))
    finally:
        renderer.close()
    logged = t.image("/flights/oracle/sparse/run000/camera/depth", "DepthImage", 0)
    np.testing.assert_array_equal(logged, depth.astype(np.float32))


def test_scores_are_coloured_from_green_to_red() -> None:
    c = score_colors(np.array([0.0, 5.0, 100.0]), worst=10.0)
    assert c[0, 1] > 200 and c[0, 0] < 40  # green
    assert c[2, 0] > 200 and c[2, 1] < 40  # red
    assert c[1, 0] > 150 and c[1, 1] > 150  # yellow halfway


def test_a_bad_rrd_path_is_refused_before_flying(tmp_path: Path) -> None:
    with pytest.raises(ViewError, match="does not exist"):
        parts_folder(tmp_path / "no" / "run.rrd")
    with pytest.raises(ViewError, match="must end in"):
        evaluate_nav([Method("oracle", "oracle")], ["sparse"], runs=1, out=tmp_path / "nav", rrd=tmp_path / "x.txt")
    assert not (tmp_path / "nav").exists()
