from __future__ import annotations

import numpy as np
import pytest

from depthkit.episodes.collect import CollectConfig, fly_episode
from depthkit.episodes.datapoints import episode_datapoints, flip_actions
from depthkit.sim.render import Renderer
from depthkit.sim.shapes import Box, Cylinder
from depthkit.sim.world import World, WorldConfig, WorldObject
from depthkit.vehicle.camera import camera_intrinsics
from depthkit.vehicle.collision import collides
from depthkit.vehicle.dynamics import Robot, RobotState, Timing

EYE = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
BOUNDS = ((-10.0, -10.0, 0.0), (20.0, 10.0, 6.0))


def wall_world(x: float) -> World:
    wall = WorldObject(1, "wall", 0.3, False, (Box((x + 0.15, 0.0, 2.0), EYE, (0.15, 8.0, 3.0)),))
    return World("wall", WorldConfig(), (wall,), BOUNDS)


def asymmetric_world(sign: float = 1.0) -> World:
    objs = (
        WorldObject(1, "box", 1.0, False, (Box((7.0, sign * 1.5, 2.0), EYE, (0.5, 0.5, 2.0)),)),
        WorldObject(2, "rod", 0.04, True, (Cylinder((5.0, sign * -0.8, 0.0), (5.0, sign * -0.8, 5.0), 0.02),)),
        WorldObject(3, "wall", 0.3, False, (Box((12.0, sign * 3.0, 2.0), EYE, (0.15, 4.0, 3.0)),)),
    )
    return World("asym" if sign > 0 else "asym-mirrored", WorldConfig(), objs, BOUNDS)


@pytest.fixture(scope="module")
def renderer():
    r = Renderer(96, 54, camera_intrinsics(96, 54), 10.0)
    yield r
    r.close()


def test_first_collision_label_is_where_the_wall_is(renderer) -> None:
    world = wall_world(6.0)
    cfg = CollectConfig(episodes=1, timeout_s=10.0, timing=Timing(horizon=15))
    start = RobotState(position=np.array([0.0, 0.0, 2.0]))
    rec = fly_episode(
        world,
        lambda pose: renderer.render(world, pose),
        cfg,
        np.random.default_rng(0),
        start=start,
        policy=lambda k, s, d: np.array([1.5, 0, 0, 0], np.float32),
    )
    assert rec.end == "collision"
    k_c = len(rec) - 1
    # geometry: the sphere (r = 0.3) touches the wall face at x = 6.0 when its centre passes 5.7
    robot, s = Robot(cfg.robot, cfg.timing), start
    for _ in range(k_c):
        s = robot.act(s, np.array([1.5, 0, 0, 0], np.float32))[-1]
    assert s.position[0] < 5.7
    assert robot.act(s, np.array([1.5, 0, 0, 0], np.float32))[-1].position[0] >= 5.7 - 1.5 * cfg.timing.dt * 10
    dp = episode_datapoints(
        np.stack(rec.partial),
        np.stack(rec.actions),
        np.array(rec.collided),
        horizon=15,
        v_max=2.0,
        rng=np.random.default_rng(0),
    )
    first = int(np.argmax(dp.labels[0])) if dp.labels[0].any() else None
    assert first == (k_c if k_c < 15 else None)
    # the wall fills the view before the crash and is nearer than at the start
    assert rec.depth[-1][27, 48] < rec.depth[0][27, 48] and rec.ids[-1][27, 48] == 1


def test_flipped_actions_in_the_mirrored_world_mirror_everything(renderer) -> None:
    world, mirrored = asymmetric_world(1.0), asymmetric_world(-1.0)
    cfg = CollectConfig(episodes=1, timeout_s=8.0)
    rng = np.random.default_rng(3)
    plan = [np.array([1.8, rng.uniform(-0.6, 0.6), 0.0, rng.uniform(-0.3, 0.3)], np.float32) for _ in range(40)]
    start = RobotState(position=np.array([0.0, 0.3, 2.0]), yaw=0.1)
    start_m = RobotState(position=np.array([0.0, -0.3, 2.0]), yaw=-0.1)
    a = fly_episode(
        world,
        lambda p: renderer.render(world, p),
        cfg,
        np.random.default_rng(0),
        start=start,
        policy=lambda k, s, d: plan[k],
    )
    b = fly_episode(
        mirrored,
        lambda p: renderer.render(mirrored, p),
        cfg,
        np.random.default_rng(0),
        start=start_m,
        policy=lambda k, s, d: flip_actions(plan[k]),
    )
    assert len(a) == len(b) and a.collided == b.collided
    for sa, sb in zip(a.states, b.states, strict=True):
        np.testing.assert_allclose(sa.position * [1, -1, 1], sb.position, atol=1e-9)
    for da, db in zip(a.depth, b.depth, strict=True):
        close = np.abs(da[:, ::-1] - db) < 0.01
        assert close.mean() > 0.99
    np.testing.assert_allclose(np.stack(a.partial) * [1, -1, 1, -1, -1, 1], np.stack(b.partial), atol=1e-5)


def test_same_seed_same_episode(renderer) -> None:
    world = asymmetric_world()
    cfg = CollectConfig(episodes=1, timeout_s=5.0)
    runs = [fly_episode(world, lambda p: renderer.render(world, p), cfg, np.random.default_rng(7)) for _ in range(2)]
    assert len(runs[0]) == len(runs[1])
    np.testing.assert_array_equal(np.stack(runs[0].actions), np.stack(runs[1].actions))
    np.testing.assert_array_equal(np.stack(runs[0].depth), np.stack(runs[1].depth))


def test_alternatives_are_what_the_robot_would_have_hit(renderer) -> None:
    from depthkit.vehicle.primitives import from_reference

    world = asymmetric_world()
    plain = CollectConfig(episodes=1, timeout_s=6.0)
    cfg = CollectConfig(episodes=1, timeout_s=6.0, alternatives=5)
    start = RobotState(position=np.array([0.0, 0.0, 2.0]))
    a = fly_episode(world, lambda p: renderer.render(world, p), plain, np.random.default_rng(5), start=start)
    b = fly_episode(world, lambda p: renderer.render(world, p), cfg, np.random.default_rng(5), start=start)
    # recording alternatives does not change the flight
    assert len(a) == len(b) and not a.alt_references
    np.testing.assert_array_equal(np.stack(a.actions), np.stack(b.actions))
    assert len(b.alt_references) == len(b) and b.alt_references[0].shape == (5, 4)
    robot, horizon = Robot(cfg.robot, cfg.timing), cfg.timing.horizon
    firsts = np.stack(b.alt_first_hit)
    assert (firsts < horizon).any() and (firsts == horizon).any()  # some hit something, some stay clear
    for k in (0, len(b) // 2, len(b) - 1):
        for ref, first in zip(b.alt_references[k], b.alt_first_hit[k], strict=True):
            s, hit_at = b.states[k], horizon
            for step in range(horizon):
                path = robot.act(s, from_reference(ref, s.yaw))
                pos = np.stack([p.position for p in path[::10]] + [path[-1].position])
                if collides(world, pos, cfg.robot.radius).any():
                    hit_at = step
                    break
                s = path[-1]
            assert first == hit_at


def test_the_planner_policy_flies_toward_the_goal_through_the_gap(renderer, tmp_path) -> None:
    from depthkit.navigation.policy import PolicyConfig, make_planner_policy
    from depthkit.store import create_store
    from tests.navigation.test_harness import gap_world

    world = gap_world()
    cfg = CollectConfig(episodes=1, timeout_s=14.0, policy="planner")
    start = RobotState(position=np.array([0.0, -2.0, 1.5]))
    store = create_store(tmp_path / "ep.zarr", width=96, height=54, max_depth_m=10.0)  # the renderer's camera
    make = make_planner_policy(PolicyConfig(explore=0.0, speed=1.5), cfg, store)
    rng = np.random.default_rng(0)
    rec = fly_episode(world, lambda p: renderer.render(world, p), cfg, rng, start=start, policy=make(world, rng))
    assert rec.end == "timeout" and not any(rec.collided)
    track = np.stack([s.position for s in rec.states])
    assert track[-1, 0] > 14.0  # through the wall at x = 10
    assert np.abs(track[:, 2] - 1.5).max() < 0.5  # holds the height it started at
    # exploring: whole horizon-long blocks of random primitives, held in the world frame
    explore = make_planner_policy(PolicyConfig(explore=1.0), cfg, store)
    rng = np.random.default_rng(1)
    rec = fly_episode(world, lambda p: renderer.render(world, p), cfg, rng, start=start, policy=explore(world, rng))
    refs = np.stack(rec.references)[: cfg.timing.horizon]
    np.testing.assert_allclose(refs, np.repeat(refs[:1], len(refs), axis=0), atol=1e-6)


def test_bad_policy_settings_are_refused() -> None:
    from depthkit.episodes.errors import EpisodeError
    from depthkit.navigation.policy import PolicyConfig

    with pytest.raises(EpisodeError, match="explore"):
        PolicyConfig(explore=1.5)
    with pytest.raises(EpisodeError, match="alternatives"):
        CollectConfig(alternatives=-1)
