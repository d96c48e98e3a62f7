"""One closed-loop run: fly a course through a world with a planner until the end, a crash
or the time limit.

The course runs along +x from the start to ``start_x + distance``; the planner knows only
the goal direction, its partial state and what the camera sees: no map, no position. The
goal direction is +x, tilted toward the course's flight height as an altimeter would tell
(the height error over `altitude_lookahead_m`), so that the choice between primitives
that climb and descend a little does not make the robot drift up or down.
A decision is taken every action step (1/3 s) and its first action flown (receding
horizon).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from depthkit.planning.planner import Decision, Planner, PlannerConfig
from depthkit.sim.poses import camera_matrix
from depthkit.sim.world import World
from depthkit.vehicle.collision import fly_step
from depthkit.vehicle.dynamics import Robot, RobotConfig, RobotState, Timing

__all__ = ["SECTION_NAMES", "NavConfig", "RunResult", "fly_course", "goal_direction", "toward_height"]

SECTION_NAMES = ("large", "mixed", "thin")


@dataclass(frozen=True)
class NavConfig:
    distance_m: float = 150.0
    speed: float = 1.0
    time_factor: float = 2.5  # time limit = factor x distance / speed
    height_m: float = 1.5
    altitude_lookahead_m: float = 5.0
    start_y_m: tuple[float, float] = (-15.0, 15.0)
    start_heading_deg: float = 30.0
    section_length_m: float = 50.0
    threshold: float = 0.5  # the planner's: safe when ĉ^uac is at most this
    neighbours: int = 0  # the planner's: yaw neighbours on each side that must be safe too
    robot: RobotConfig = field(default_factory=RobotConfig)
    timing: Timing = field(default_factory=Timing)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class RunResult:
    success: bool
    outcome: str  # "success", "collision" or "timeout"
    collision_section: str | None
    collision_point: list[float] | None
    path_length_m: float
    duration_s: float
    mean_speed: float
    decisions: int
    decisions_per_s: float  # wall-clock planning rate
    dead_ends: int
    trajectory: np.ndarray  # (n, 3)

    def summary(self) -> dict[str, Any]:
        d = {k: v for k, v in asdict(self).items() if k != "trajectory"}
        return d


def goal_direction(z: float, cfg: NavConfig) -> np.ndarray:
    """+x, tilted up or down toward the course's flight height."""
    return toward_height(z, cfg.height_m, cfg.altitude_lookahead_m)


def toward_height(z: float, height_m: float, lookahead_m: float) -> np.ndarray:
    """The unit vector along +x that regains `height_m` from `z` over `lookahead_m`."""
    d = np.array([lookahead_m, 0.0, height_m - z])
    return d / np.linalg.norm(d)


def fly_course(
    world: World,
    make_scorer: Callable[[Callable[[], tuple[np.ndarray, float]], np.ndarray], Any],
    render: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    cfg: NavConfig,
    start: RobotState,
    planner_config: PlannerConfig | None = None,
    on_decision: Callable[[RobotState, np.ndarray, Decision, PlannerConfig], None] | None = None,
) -> RunResult:
    """Fly from `start` toward +x for `cfg.distance_m`.

    `make_scorer(pose_fn, depth)` returns the scorer for one decision, given a function for
    the robot's pose (only geometry oracles may use it) and the depth image just rendered.
    `on_decision(state, depth, decision, planner config)` sees every decision (e.g.
    `depthkit.view.flight.FlightRecorder`); it is not timed.
    """
    robot = Robot(cfg.robot, cfg.timing)
    pcfg = planner_config or PlannerConfig(
        speed=cfg.speed, horizon=cfg.timing.horizon, threshold=cfg.threshold, neighbours=cfg.neighbours
    )
    state = start
    goal_x = start.position[0] + cfg.distance_m
    limit_s = cfg.time_factor * cfg.distance_m / max(cfg.speed, 1e-6)
    trace = [state.position.copy()]
    t_sim = 0.0
    decisions = dead_ends = 0
    wall = 0.0
    outcome, hit_at = "timeout", None
    while t_sim < limit_s:
        depth, _ = render(camera_matrix(state.position, state.yaw, state.pitch, state.roll))
        tick = time.perf_counter()
        current = state

        def pose_fn(s: RobotState = current) -> tuple[np.ndarray, float]:
            return s.position.copy(), s.yaw

        scorer = make_scorer(pose_fn, depth)
        goal = goal_direction(state.position[2], cfg)
        decision = Planner(scorer, pcfg).decide(state.partial(), goal, state.yaw)
        wall += time.perf_counter() - tick
        if on_decision is not None:
            on_decision(state, depth, decision, pcfg)
        decisions += 1
        dead_ends += int(decision.dead_end)
        path, hit_at = fly_step(world, robot, state, decision.action)
        t_sim += cfg.timing.action_dt
        if hit_at is not None:
            trace.append(hit_at)
            outcome = "collision"
            break
        state = path[-1]
        trace.append(state.position.copy())
        if state.position[0] >= goal_x:
            outcome = "success"
            break
    traj = np.stack(trace)
    length = float(np.linalg.norm(np.diff(traj, axis=0), axis=1).sum())
    section = None
    if hit_at is not None:
        k = int(np.clip(hit_at[0] // cfg.section_length_m, 0, len(SECTION_NAMES) - 1))
        section = SECTION_NAMES[k]
    return RunResult(
        success=outcome == "success",
        outcome=outcome,
        collision_section=section,
        collision_point=None if hit_at is None else [float(v) for v in hit_at],
        path_length_m=length,
        duration_s=t_sim,
        mean_speed=length / t_sim if t_sim else 0.0,
        decisions=decisions,
        decisions_per_s=decisions / wall if wall else 0.0,
        dead_ends=dead_ends,
        trajectory=traj,
    )
