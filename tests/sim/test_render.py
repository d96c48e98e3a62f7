"""Offscreen renders against the analytic ray-cast oracle, and thin-rod geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from depthkit.sim.poses import camera_matrix, sample_poses
from depthkit.sim.render import Renderer
from depthkit.sim.shapes import Cylinder, HalfSpace
from depthkit.sim.world import World, WorldConfig, WorldObject, generate_world, preset_config
from tests.sim.conftest import INTR, MAX_DEPTH, H, W, small_config
from tests.sim.raycast import oracle_frame


@pytest.fixture(scope="module")
def world() -> World:
    return generate_world(small_config(seed=7))


@pytest.fixture(scope="module")
def frames(world: World, renderer: Renderer) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(3)
    poses = sample_poses(world, 4, rng, mode="path") + sample_poses(world, 2, rng, mode="random")
    return [(p.matrix, *renderer.render(world, p.matrix)) for p in poses]


def test_ids_and_depth_match_the_ray_cast_oracle(
    world: World, frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
) -> None:
    id_agree, depth_ok, n, objects_seen = 0, 0, 0, set()
    for pose, depth, ids in frames:
        o_depth, o_ids = oracle_frame(world, pose, INTR, W, H, MAX_DEPTH)
        id_agree += int((ids == o_ids).sum())
        depth_ok += int((np.abs(depth - o_depth) <= 0.01).sum())
        n += ids.size
        objects_seen |= set(np.unique(o_ids).tolist()) - {0}
    labels = {world.object(i).label for i in objects_seen}
    assert len(objects_seen) >= 8 and {"ground"} < labels  # the frames show a real scene
    assert id_agree / n >= 0.999, f"ids agree on {id_agree / n:.5f} of pixels"
    assert depth_ok / n >= 0.99, f"depth within 1 cm on {depth_ok / n:.5f} of pixels"


def test_no_id_without_depth_and_background_is_max_range(
    frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
) -> None:
    for _, depth, ids in frames:
        assert depth.dtype == np.float32 and ids.dtype == np.uint16
        assert np.all(depth[ids > 0] < MAX_DEPTH)
        assert np.all(depth[ids > 0] > 0)
        assert np.all(depth[ids == 0] == np.float32(MAX_DEPTH))


def _rod_world(distance: float, lateral: float, diameter: float = 0.04) -> World:
    rod = Cylinder((distance, lateral, -5.0), (distance, lateral, 5.0), diameter / 2)
    objects = (WorldObject(1, "rod", diameter, diameter < 0.05, (rod,)),)
    return World("rod", WorldConfig(), objects, ((0.0, -5.0, -5.0), (10.0, 5.0, 5.0)))


@pytest.mark.parametrize("distance", [1.0, 2.0, 4.0, 6.0, 8.0])
@pytest.mark.parametrize("roll_deg", [0.0, 25.0])
def test_thin_rod_width_and_no_holes(renderer: Renderer, distance: float, roll_deg: float) -> None:
    lateral = 0.0137 * distance  # off the pixel grid
    world = _rod_world(distance, lateral)
    depth, ids = renderer.render(world, camera_matrix(np.zeros(3), 0.0, 0.0, math.radians(roll_deg)))
    rows = np.flatnonzero((ids == 1).any(axis=1))
    assert rows.size == H  # the rod crosses every row
    expected = INTR.fx * 0.04 / distance / math.cos(math.radians(roll_deg))  # pixels per row
    counts = (ids == 1).sum(axis=1)
    assert counts.min() >= 1  # no holes
    assert np.all(np.abs(counts - expected) < 1.0 + 0.03 * expected), (counts.min(), counts.max(), expected)
    if roll_deg == 0.0:  # every row alike: floor or ceil of the width
        assert np.unique(counts).size == 1
        rod = depth[ids == 1]
        assert rod.min() >= distance - 0.02 - 0.005 and rod.max() <= distance + 0.005
    else:  # rows cross the rod at every sub-pixel phase
        assert abs(counts.mean() - expected) < 0.1 + 0.03 * expected


def test_far_plane_clips_to_max_range(renderer: Renderer) -> None:
    wall = HalfSpace((-1.0, 0.0, 0.0), -12.0)  # solid beyond x = 12 m
    world = World(
        "far", WorldConfig(), (WorldObject(1, "wall", 100.0, False, (wall,)),), ((0.0, -5.0, -5.0), (12.0, 5.0, 5.0))
    )
    depth, ids = renderer.render(world, camera_matrix(np.zeros(3), 0.0))
    assert np.all(ids == 0) and np.all(depth == np.float32(MAX_DEPTH))
    near = World(
        "near",
        WorldConfig(),
        (WorldObject(1, "wall", 100.0, False, (HalfSpace((-1.0, 0.0, 0.0), -6.0),)),),
        ((0.0, -5.0, -5.0), (6.0, 5.0, 5.0)),
    )
    depth, ids = renderer.render(near, camera_matrix(np.zeros(3), 0.0))
    assert np.all(ids == 1) and np.allclose(depth, 6.0, atol=2e-3)


def test_rendering_is_deterministic(world: World, renderer: Renderer) -> None:
    pose = sample_poses(world, 1, np.random.default_rng(11), mode="random")[0].matrix
    a = renderer.render(world, pose)
    b = Renderer(W, H, INTR, MAX_DEPTH).render(generate_world(small_config(seed=7)), pose)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_objects_in_the_image_corners_near_the_far_plane_are_drawn(renderer: Renderer) -> None:
    # depth 9.5 m towards a corner: about 13 m away, farther than the sensor range
    u, v, z = 2.0, 2.0, 9.5
    x = (u - INTR.cx) / INTR.fx * z
    y = (v - INTR.cy) / INTR.fy * z
    p = np.array([z, -x, -y])  # optical (x right, y down, z fwd) -> world for yaw 0 at the origin
    rod = Cylinder((float(p[0]), float(p[1]), float(p[2]) - 1.0), (float(p[0]), float(p[1]), float(p[2]) + 1.0), 0.3)
    world = World(
        "corner",
        WorldConfig(),
        (WorldObject(1, "cylinder", 0.6, False, (rod,)),),
        ((0.0, -10.0, -10.0), (12.0, 10.0, 10.0)),
    )
    assert np.linalg.norm(p) > MAX_DEPTH
    pose = camera_matrix(np.zeros(3), 0.0)
    depth, ids = renderer.render(world, pose)
    o_depth, o_ids = oracle_frame(world, pose, INTR, W, H, MAX_DEPTH)
    assert ids[int(v), int(u)] == 1 and (o_ids == 1).sum() > 100
    assert np.mean(ids == o_ids) > 0.999 and abs(depth[int(v), int(u)] - o_depth[int(v), int(u)]) < 0.01


def test_hiding_tiles_changes_no_pixel(renderer: Renderer) -> None:
    world = generate_world(preset_config("dense", seed=0))
    poses = sample_poses(world, 6, np.random.default_rng(5), mode="random")
    with Renderer(W, H, INTR, MAX_DEPTH, cull=False) as everything:
        for p in poses:
            a, b = renderer.render(world, p.matrix), everything.render(world, p.matrix)
            assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
