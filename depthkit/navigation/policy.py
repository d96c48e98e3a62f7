"""The planner as the collector's policy: goal-directed flight, with random primitives mixed in.

Random-primitive episodes rarely look like flight under the planner (steady speed toward a
goal, obstacles ahead that it steers around), and a CPN trained only on them is
uncalibrated exactly where it is used. This policy flies the planner toward +x at a fixed
height, fed by any scorer: the geometry oracle (an expert that sees the world) or a trained
CPN (each round of collection then visits the states the last model leads to, as DAgger).
With probability `explore` a horizon-long block instead holds a random primitive, so the
episodes still end in collisions from those very states.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from depthkit.episodes.collect import CollectConfig, Policy, PolicyFactory, PolicyMaker
from depthkit.episodes.errors import EpisodeError
from depthkit.navigation.run import toward_height
from depthkit.planning.planner import Planner, PlannerConfig
from depthkit.sim.world import World
from depthkit.store.store import Store
from depthkit.vehicle.dynamics import RobotState
from depthkit.vehicle.primitives import from_reference, random_reference

__all__ = ["PolicyConfig", "make_planner_policy", "planner_policy", "planner_policy_factory", "planner_policy_maker"]

# make_scorer(pose_fn, depth) -> scorer, as `fly_course` takes it
ScorerMaker = Callable[[Callable[[], tuple[np.ndarray, float]], np.ndarray], Any]


@dataclass(frozen=True)
class PolicyConfig:
    scorer: str = "oracle"  # "oracle" or a CPN checkpoint
    vae: str | None = None  # the seVAE for a CPN that reads latents
    explore: float = 0.25  # chance that a horizon-long block flies a random primitive instead
    speed: float = 1.5
    altitude_lookahead_m: float = 5.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.explore <= 1.0:
            raise EpisodeError(f"--explore must be between 0 and 1, got {self.explore}")
        if not 0 < self.speed < np.inf:  # NaN fails too
            raise EpisodeError(f"--speed must be positive and finite, got {self.speed}")

    def describe(self) -> str:
        vae = f", vae={self.vae}" if self.vae else ""
        return f"planner(scorer={self.scorer}{vae}, explore={self.explore}, speed={self.speed})"


def planner_policy(
    make_scorer: ScorerMaker, cfg: PolicyConfig, collect: CollectConfig, rng: np.random.Generator
) -> Policy:
    """One episode's policy; the height it holds is the one it starts at."""
    t = collect.timing
    pcfg = PlannerConfig(speed=cfg.speed, horizon=t.horizon)
    held: dict[str, Any] = {"height": None, "reference": None}

    def policy(step: int, state: RobotState, depth: np.ndarray) -> np.ndarray:
        if held["height"] is None:
            held["height"] = float(state.position[2])
        if step % t.horizon == 0:
            held["reference"] = (
                random_reference(rng, t.v_max, state, collect.hfov_deg) if rng.random() < cfg.explore else None
            )
        if held["reference"] is not None:
            return from_reference(held["reference"], state.yaw)

        def pose(s: RobotState = state) -> tuple[np.ndarray, float]:
            return s.position.copy(), s.yaw

        goal = toward_height(float(state.position[2]), held["height"], cfg.altitude_lookahead_m)
        decision = Planner(make_scorer(pose, depth), pcfg).decide(state.partial(), goal, state.yaw)
        return decision.action

    return policy


def planner_policy_factory(cfg: PolicyConfig, collect: CollectConfig, max_depth_m: float, fx: float) -> PolicyFactory:
    """Loads a CPN (if any) once; returns the per-episode policy maker for `collect_episodes`."""
    learned: ScorerMaker | None = None
    if cfg.scorer != "oracle":
        from depthkit.navigation.evaluate import Method, learned_scorer_factory

        learned = learned_scorer_factory(Method("collect", cfg.scorer, cfg.vae), max_depth_m, False, fx)

    def make(world: World, rng: np.random.Generator) -> Policy:
        if learned is not None:
            return planner_policy(learned, cfg, collect, rng)
        from depthkit.navigation.scorers import geometry_scorer

        def oracle(pose: Callable[[], tuple[np.ndarray, float]], depth: np.ndarray) -> Any:
            return geometry_scorer(
                world, pose, collect.robot.radius, collect.timing.action_dt, ceiling_m=collect.ceiling_m
            )

        return planner_policy(oracle, cfg, collect, rng)

    return make


def make_planner_policy(cfg: PolicyConfig, collect: CollectConfig, store: Store) -> PolicyFactory:
    """`planner_policy_factory` for collecting into `store`: the camera `collect_episodes`
    renders with there (`CollectConfig.intrinsics`) and the store's depth range."""
    meta = store.meta
    return planner_policy_factory(cfg, collect, meta.max_depth_m, collect.intrinsics(meta.width, meta.height).fx)


def planner_policy_maker(cfg: PolicyConfig) -> PolicyMaker:
    """`make_planner_policy` bound to `cfg`, for `collect_worlds`: picklable, so each task
    (in this process or a Dask worker) builds its planner where it runs."""
    return partial(make_planner_policy, cfg)
