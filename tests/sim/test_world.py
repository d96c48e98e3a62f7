"""World generation: layout, determinism, serialisation and exact signed distance."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull, cKDTree

from depthkit.sim.collision import CollisionModel
from depthkit.sim.poisson import poisson_disc
from depthkit.sim.poses import sample_poses
from depthkit.sim.shapes import Box, Convex, Cylinder, Sphere, rotation_z
from depthkit.sim.world import PRESETS, THIN_LIMIT_M, World, WorldConfig, generate_world, preset_config
from tests.sim.conftest import small_config


def test_presets_have_the_papers_radii() -> None:
    assert PRESETS == {"sparse": (6.5, 6.5, 4.5, 3.5), "medium": (6.25, 6.25, 3.5, 3.0), "dense": (6.0, 6.0, 3.0, 2.5)}
    with pytest.raises(ValueError, match="unknown preset"):
        preset_config("crowded")


def test_poisson_disc_keeps_its_radius() -> None:
    pts = poisson_disc(50.0, 50.0, 3.0, np.random.default_rng(0))
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 1e9
    assert d.min() >= 3.0 and len(pts) > 150  # 50 x 50 m at 3 m: roughly 0.7 * area / r^2
    assert pts.min() >= 0 and pts.max() < 50


def test_full_size_world_sections_follow_the_paper() -> None:
    world = generate_world(preset_config("dense", seed=5))
    large = {"box", "cylinder", "sphere", "rock", "wall"}
    sections: list[set[str]] = [set(), set(), set()]
    for o in world.objects:
        if o.label == "ground":
            continue
        c, _ = o.shapes[0].bounding_sphere()
        sections[min(int(c[0] // 50.0), 2)].add("large" if o.label in large else "thin")
        assert (o.label in large) != o.thin
    assert sections == [{"large"}, {"large", "thin"}, {"thin"}]
    assert [o.instance for o in world.objects] == list(range(1, len(world.objects) + 1))
    assert world.bounds[1][0] == 150.0


def test_same_seed_same_world_and_round_trip() -> None:
    a, b = generate_world(small_config(seed=3)), generate_world(small_config(seed=3))
    assert a.to_dict() == b.to_dict()
    assert generate_world(small_config(seed=4)).to_dict() != a.to_dict()
    again = World.from_dict(a.to_dict())
    assert again.to_dict() == a.to_dict()
    cfg = small_config(seed=3, ceiling_m=4.0, side_walls=True)
    assert WorldConfig.from_dict(cfg.to_dict()) == cfg


def test_thin_objects_are_thin() -> None:
    world = generate_world(small_config(seed=1))
    thin = [o for o in world.objects if o.thin]
    assert {o.label for o in thin} == {"rod", "wire", "branch"}
    for o in world.objects:
        assert o.thin == (o.width_m < THIN_LIMIT_M)
        if o.thin:
            assert 0.01 <= o.width_m < THIN_LIMIT_M
            for s in o.shapes:
                assert isinstance(s, (Cylinder, Sphere)) and 2 * s.radius == pytest.approx(o.width_m)


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"radii": (0.0, 4.0, 2.0, 1.5)}, "r1 must be positive"),
        ({"radii": (4.0, 4.0, 60.0, 1.5)}, "fits nothing"),
        ({"radii": (4.0, 4.0, 2.0, 0.01)}, "would place about"),
        ({"section_length_m": -1.0}, "section size"),
        ({"thin_width_m": (0.01, 0.08)}, "thin_width_m"),
        ({"large_size_m": (2.0, 1.0)}, "large_size_m"),
    ],
)
def test_configs_that_make_no_world(overrides: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        generate_world(small_config(**overrides))


def _surface(shape: Box | Cylinder | Sphere | Convex) -> trimesh.Trimesh:
    if isinstance(shape, Sphere):
        return trimesh.creation.icosphere(subdivisions=6, radius=shape.radius).apply_translation(shape.center)
    if isinstance(shape, Cylinder):
        return trimesh.creation.cylinder(radius=shape.radius, segment=np.array([shape.a, shape.b]), sections=512)
    v, f = shape.mesh()
    return trimesh.Trimesh(v, f)


@pytest.mark.parametrize(
    "shape",
    [
        Box((1.0, 2.0, 1.5), tuple(map(tuple, rotation_z(0.7))), (0.5, 1.2, 1.5)),
        Cylinder((0.0, 0.0, 0.0), (1.0, 0.5, 2.0), 0.4),
        Sphere((0.5, -0.5, 1.0), 0.8),
        Convex.hull(np.random.default_rng(2).normal(size=(14, 3))),
    ],
)
def test_signed_distance_is_exact(shape: Box | Cylinder | Sphere | Convex) -> None:
    mesh = _surface(shape)
    surface, _ = trimesh.sample.sample_surface_even(mesh, 60000, seed=1)
    c, r = shape.bounding_sphere()
    pts = c + np.random.default_rng(0).uniform(-1.0, 1.0, size=(400, 3)) * (r + 1.0)
    sdf = shape.signed_distance(pts)
    nearest = cKDTree(surface).query(pts)[0]
    hull = ConvexHull(np.asarray(mesh.vertices))  # every shape here is convex
    inside = (pts @ hull.equations[:, :3].T + hull.equations[:, 3]).max(axis=1) <= 0
    clear = np.abs(sdf) > 0.01
    assert np.array_equal((sdf < 0)[clear], inside[clear]) and inside.any() and (~inside).any()
    assert np.allclose(np.abs(sdf), nearest, atol=0.02)  # the samples lie within ~1 cm of each other
    assert np.allclose(CollisionModel([shape], [1]).signed_distance(pts), sdf)


def test_world_signed_distance_and_pose_clearance() -> None:
    world = generate_world(small_config(seed=2))
    pts = np.random.default_rng(1).uniform([0, -6, -0.5], [48, 6, 5], size=(300, 3))
    brute = np.min([s.signed_distance(pts) for o in world.objects for s in o.shapes], axis=0)
    assert np.allclose(world.signed_distance(pts), brute)
    for mode in ("path", "random"):
        poses = sample_poses(world, 12, np.random.default_rng(0), mode=mode, clearance_m=0.6)
        eyes = np.array([p.matrix[:3, 3] for p in poses])
        assert len(poses) == 12 and np.all(world.signed_distance(eyes) >= 0.6)
        for p in poses:
            r = p.matrix[:3, :3]
            assert np.allclose(r.T @ r, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
            assert abs(r[2, 2]) < np.sin(np.radians(30)) and r[2, 1] < -np.cos(np.radians(30))  # level-ish
    path = sample_poses(world, 12, np.random.default_rng(0), mode="path")
    eyes = np.array([p.matrix[:3, 3] for p in path])
    times = np.array([p.time_s for p in path])
    hops = np.linalg.norm(np.diff(eyes, axis=0), axis=1)
    assert np.all(np.diff(times) > 0) and np.all(hops <= np.diff(times) + 1e-9)  # one flight at 1 m/s
    assert eyes[-1, 0] - eyes[0, 0] > 15  # down the course


def test_limited_signed_distance_is_exact_near_and_bounded_far() -> None:
    world = generate_world(preset_config("dense", seed=3))
    rng = np.random.default_rng(0)
    for centre in ([10.0, 0.0, 1.5], [75.0, 4.0, 1.0], [140.0, -6.0, 2.0]):
        pts = np.asarray(centre) + rng.uniform(-4, 4, (600, 3)) * [1, 1, 0.3]
        exact = world.signed_distance(pts)
        limited = world.signed_distance(pts, limit=0.5)
        near = exact <= 0.5
        assert near.any() and (~near).any()
        np.testing.assert_allclose(limited[near], exact[near])
        assert np.all(limited[~near] >= 0.5)
