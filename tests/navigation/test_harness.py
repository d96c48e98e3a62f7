from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from depthkit.navigation import NavConfig, fly_course, geometry_scorer, ignore_obstacles_scorer
from depthkit.sim.render import Renderer
from depthkit.sim.shapes import Box
from depthkit.sim.world import World, WorldConfig, WorldObject
from depthkit.vehicle.camera import camera_intrinsics
from depthkit.vehicle.dynamics import RobotState

EYE = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def gap_world() -> World:
    """A wall across the course at x = 10 with a 3 m gap centred at y = 2."""
    left = WorldObject(1, "wall", 0.3, False, (Box((10.15, 12.0, 3.0), EYE, (0.15, 8.5, 3.0)),))
    right = WorldObject(2, "wall", 0.3, False, (Box((10.15, -8.0, 3.0), EYE, (0.15, 8.5, 3.0)),))
    return World("gap", WorldConfig(), (left, right), ((-5.0, -20.0, 0.0), (40.0, 20.0, 6.0)))


@pytest.fixture(scope="module")
def renderer():
    r = Renderer(64, 36, camera_intrinsics(64, 36), 10.0)
    yield r
    r.close()


def run(world, scorer_kind, renderer, neighbours=0):
    cfg = NavConfig(distance_m=20.0, speed=1.5, neighbours=neighbours)
    start = RobotState(position=np.array([0.0, -2.0, 1.5]))

    def make(pose, depth):
        if scorer_kind == "oracle":
            return geometry_scorer(world, pose, cfg.robot.radius, cfg.timing.action_dt)
        return ignore_obstacles_scorer()

    return fly_course(world, make, lambda p: renderer.render(world, p), cfg, start)


def test_oracle_scorer_finds_the_gap(renderer) -> None:
    result = run(gap_world(), "oracle", renderer)
    assert result.success and result.outcome == "success"
    crossing = result.trajectory[np.argmin(np.abs(result.trajectory[:, 0] - 10.15))]
    assert 0.8 < crossing[1] < 3.2  # went through the gap
    assert result.path_length_m > 20.0 and result.decisions > 0 and result.mean_speed > 0.5


def test_a_margin_around_obstacles_still_finds_the_gap(renderer) -> None:
    result = run(gap_world(), "oracle", renderer, neighbours=2)
    assert result.success
    crossing = result.trajectory[np.argmin(np.abs(result.trajectory[:, 0] - 10.15))]
    assert 0.8 < crossing[1] < 3.2


def test_scorer_ignoring_obstacles_hits_the_wall(renderer) -> None:
    result = run(gap_world(), "blind", renderer)
    assert not result.success and result.outcome == "collision"
    assert result.collision_point is not None and 9.0 < result.collision_point[0] < 10.2
    assert result.collision_section == "large"


def test_runs_are_deterministic(renderer) -> None:
    a = run(gap_world(), "oracle", renderer)
    b = run(gap_world(), "oracle", renderer)
    np.testing.assert_array_equal(a.trajectory, b.trajectory)


def test_evaluate_writes_table_and_pictures(tmp_path) -> None:
    from depthkit.navigation.evaluate import Method, evaluate_nav

    cfg = NavConfig(distance_m=4.0, speed=1.5)
    table = evaluate_nav(
        [Method("oracle", "oracle")], ["sparse"], runs=1, config=cfg, seed=1, out=tmp_path, width=64, height=36
    )
    assert len(table) == 1 and table[0]["runs"] == 1
    assert table[0]["success_pct"] in (0.0, 100.0)
    assert (tmp_path / "table.md").read_text().startswith("| method | sparse |")
    (picture,) = (tmp_path / "runs").glob("*.png")
    with Image.open(picture) as im:  # the course from above, axes in metres, the title above the map
        assert im.size[0] == 1500 and im.text["Title"].startswith("oracle, sparse course, run 0: ")
    (line,) = (tmp_path / "runs.jsonl").read_text().splitlines()
    assert json.loads(line)["outcome"] in ("success", "collision", "timeout")
    again = evaluate_nav(
        [Method("oracle", "oracle")], ["sparse"], runs=1, config=cfg, seed=1, out=tmp_path / "b", width=64, height=36
    )
    wall_clock = "decisions_per_s"
    assert [{k: v for k, v in t.items() if k != wall_clock} for t in again] == [
        {k: v for k, v in t.items() if k != wall_clock} for t in table
    ]  # same seed, same runs


def test_goal_direction_holds_the_flight_height() -> None:
    from depthkit.navigation.run import goal_direction

    cfg = NavConfig(height_m=1.5)
    level, low, high = goal_direction(1.5, cfg), goal_direction(0.5, cfg), goal_direction(3.0, cfg)
    assert np.allclose(level, [1.0, 0.0, 0.0])
    assert low[2] > 0 > high[2] and np.isclose(np.linalg.norm(low), 1.0)


def test_flight_checks_the_last_substep_as_collection_does(renderer) -> None:
    """A wall touched only at the very end of the first action step ends the run at that step."""
    from depthkit.planning.planner import Planner, PlannerConfig
    from depthkit.vehicle.collision import step_collision
    from depthkit.vehicle.dynamics import Robot

    cfg = NavConfig(distance_m=20.0, speed=1.5)
    start = RobotState(position=np.array([0.0, 0.0, cfg.height_m]))
    pcfg = PlannerConfig(speed=cfg.speed, horizon=cfg.timing.horizon, threshold=cfg.threshold)
    scorer = ignore_obstacles_scorer()
    decision = Planner(scorer, pcfg).decide(start.partial(), np.array([1.0, 0.0, 0.0]), start.yaw)
    path = np.stack([s.position for s in Robot(cfg.robot, cfg.timing).act(start, decision.action)])
    end, last_frame = path[-1], path[:: cfg.timing.substeps_per_frame][-1]
    face = end[0] + cfg.robot.radius - 0.005
    assert last_frame[0] + cfg.robot.radius < face  # the frame substeps alone would miss it
    wall = WorldObject(1, "wall", 0.3, False, (Box((face + 0.15, 0.0, 3.0), EYE, (0.15, 10.0, 3.0)),))
    world = World("wall", WorldConfig(), (wall,), ((-5.0, -20.0, 0.0), (40.0, 20.0, 6.0)))
    hit = step_collision(world, path, cfg.timing.substeps_per_frame, cfg.robot.radius)
    assert hit is not None and np.allclose(hit, end)
    result = fly_course(world, lambda pose, depth: scorer, lambda p: renderer.render(world, p), cfg, start)
    assert result.outcome == "collision" and result.decisions == 1
    np.testing.assert_allclose(result.collision_point, end, atol=1e-9)
