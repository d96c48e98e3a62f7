from __future__ import annotations

import numpy as np

from depthkit.sim.shapes import Box
from depthkit.sim.world import World, WorldConfig, WorldObject
from depthkit.vehicle import Robot, RobotState, Timing, collides, collision_substeps, fly_step, step_collision

EYE = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def wall_world(x: float) -> World:
    """A wall whose face is at `x`, across y in ±8 m, up to 5 m."""
    wall = WorldObject(1, "wall", 0.3, False, (Box((x + 0.15, 0.0, 2.0), EYE, (0.15, 8.0, 3.0)),))
    return World("wall", WorldConfig(), (wall,), ((-10.0, -10.0, 0.0), (20.0, 10.0, 6.0)))


def test_collides_counts_ground_and_ceiling() -> None:
    world = wall_world(6.0)
    pts = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 0.2], [0.0, 0.0, 3.9], [5.8, 0.0, 2.0]])
    assert collides(world, pts, 0.3, ceiling_m=4.0).tolist() == [False, True, True, True]
    assert collides(world, pts, 0.3).tolist() == [False, True, False, True]


def test_a_step_is_checked_at_every_frame_and_at_its_end() -> None:
    assert collision_substeps(50, 10) == [0, 10, 20, 30, 40, 49]
    assert collision_substeps(41, 10) == [0, 10, 20, 30, 40, 40]  # the same count whatever the length
    t = Timing()
    checks = len(collision_substeps(t.substeps_per_action, t.substeps_per_frame))
    assert Robot().rollout_positions(RobotState(position=np.array([0.0, 0.0, 2.0])), np.zeros((1, 4)), 2).shape == (
        1,
        2,
        checks,
        3,
    )


def test_step_collision_reports_the_first_checked_point_that_hits() -> None:
    world = wall_world(5.9)
    path = np.stack([np.linspace(4.0, 6.0, 50), np.zeros(50), np.full(50, 2.0)], axis=1)
    hit = step_collision(world, path, 10, 0.3)
    # checked at x = 4.0, 4.41, 4.82, 5.22, 5.63, 6.0: 5.63 is the first within 0.3 m of the face at 5.9
    assert hit is not None and np.allclose(hit, path[40])
    assert step_collision(world, path[:20], 10, 0.3) is None


def test_fly_step_is_the_robots_step_and_its_collision_test() -> None:
    robot = Robot()
    start = RobotState(position=np.array([0.0, 0.0, 2.0]), velocity=np.array([2.0, 0.0, 0.0]))
    action = np.array([2.0, 0.0, 0.0, 0.0], np.float32)
    path, hit = fly_step(wall_world(6.0), robot, start, action)
    want = robot.act(start, action)
    assert hit is None and len(path) == len(want)
    np.testing.assert_array_equal(path[-1].position, want[-1].position)
    end = want[-1].position[0]
    path, hit = fly_step(wall_world(end + 0.25), robot, start, action)
    assert hit is not None and np.allclose(hit, want[-1].position)  # only the last substep is that close
    _, hit = fly_step(wall_world(20.0), robot, start, action, ceiling_m=2.2)
    assert hit is not None and np.allclose(hit, want[0].position)  # the first substep is already too high
