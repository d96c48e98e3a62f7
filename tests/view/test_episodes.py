from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from depthkit.episodes.collect import CollectConfig, collect_episodes
from depthkit.sim.world import WorldConfig, generate_world
from depthkit.store import create_store, open_store
from depthkit.store import format as fmt
from depthkit.view import read_rrd, view_store
from depthkit.view.errors import ViewError


@pytest.fixture(scope="module")
def episode_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("episodes") / "ep.zarr"
    store = create_store(path, height=36, width=64)
    collect_episodes(store, CollectConfig(preset="dense", episodes=3, episodes_per_world=3, timeout_s=3.0, seed=1))
    return path


def test_episodes_show_path_primitive_crash_and_posed_depth(episode_store: Path, tmp_path: Path) -> None:
    store = open_store(episode_store)
    sid = store.shard_ids(fmt.EPISODES)[0]
    shard = store.shard(sid, fmt.EPISODES)
    steps = shard.read(["episode", "position", "reference", "collided", "depth"])
    out = tmp_path / "ep.rrd"
    summary = view_store(episode_store, out, episodes="0:2")
    base = f"/episodes/{sid}"
    n0, n1 = (int((steps["episode"] == e).sum()) for e in (0, 1))
    assert summary.frames == {f"{base[1:]}/ep000": n0, f"{base[1:]}/ep001": n1}
    t = read_rrd(out, "step")
    ents = t.entities()
    for e in ("ep000", "ep001"):
        for part in ("trajectory", "vehicle", "primitive", "camera", "camera/depth"):
            assert f"{base}/{e}/{part}" in ents
    assert f"{base}/ep002/vehicle" not in ents
    assert t.rows(f"{base}/ep000/vehicle", "Points3D:positions") == list(range(n0))
    # the whole path, static
    strip = t.table.column(f"{base}/ep000/trajectory:LineStrips3D:strips").to_pylist()[0][0]
    np.testing.assert_allclose(np.asarray(strip), steps["position"][:n0], rtol=1e-6)
    # the held primitive at step 1: from the vehicle along v_ref for the horizon (15 x 1/3 s)
    k = t.rows(f"{base}/ep000/primitive", "LineStrips3D:strips").index(1)
    line = np.asarray(t.table.column(f"{base}/ep000/primitive:LineStrips3D:strips")[k].as_py()[0])
    np.testing.assert_allclose(line[0], steps["position"][1], rtol=1e-6)
    np.testing.assert_allclose(line[1] - line[0], steps["reference"][1][:3] * 5.0, rtol=1e-5, atol=1e-6)
    # depth pixels as stored, at the step's time
    depth = t.image(f"{base}/ep000/camera/depth", "DepthImage", 2)
    np.testing.assert_array_equal(depth, steps["depth"][2])
    # a crash is marked where the episode ended
    if steps["collided"][n0 - 1]:
        pts = t.table.column(f"{base}/ep000/collision:Points3D:positions").to_pylist()[0]
        np.testing.assert_allclose(pts[0], steps["position"][n0 - 1], rtol=1e-6)
    # the world the episodes flew in: one box, capsule or sphere per obstacle shape
    world = generate_world(WorldConfig.from_dict(shard.extra["config"]["world"]))
    n_shapes = sum(len(o.shapes) for o in world.objects if o.shapes[0].kind in ("box", "cylinder", "sphere"))
    logged = 0
    for kind, comp in (
        ("boxes", "Boxes3D:centers"),
        ("capsules", "Capsules3D:lengths"),
        ("spheres", "Points3D:positions"),
    ):
        col = f"{base}/world/{kind}:{comp}"
        if col in t.columns:
            logged += len(t.table.column(col).to_pylist()[0])
    assert logged >= n_shapes > 0


def test_episode_selection_errors(episode_store: Path, tmp_path: Path) -> None:
    with pytest.raises(ViewError, match="no episode matches"):
        view_store(episode_store, tmp_path / "e.rrd", episodes="40:50")
    with pytest.raises(ViewError, match=r"has no frame shards to view \(it has episodes"):
        view_store(episode_store, tmp_path / "e.rrd")
    assert not (tmp_path / "e.rrd").exists()
