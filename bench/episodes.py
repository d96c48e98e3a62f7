"""Collision-episode collection speed: steps/s and where the time goes; datapoints built/s.

Also the two costs of planner-driven collection with alternatives: one geometry-oracle
query (256 primitives x 45 points) with exact signed distances vs those limited to the
collision radius (far primitives culled), and K alternatives flown and checked per step.

Usage: python bench/episodes.py [--steps 300] [--preset dense]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from depthkit.episodes.collect import CollectConfig, alternatives
from depthkit.episodes.datapoints import episode_datapoints
from depthkit.sim.poses import camera_matrix
from depthkit.sim.render import Renderer
from depthkit.sim.world import World, generate_world, preset_config
from depthkit.vehicle.camera import camera_intrinsics
from depthkit.vehicle.collision import collides
from depthkit.vehicle.dynamics import Robot, RobotState
from depthkit.vehicle.primitives import PrimitiveLibrary, from_reference, sample_primitive, to_reference


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--preset", default="dense")
    args = ap.parse_args()
    cfg = CollectConfig(preset=args.preset)
    world = generate_world(preset_config(args.preset, seed=0))
    renderer = Renderer(480, 270, camera_intrinsics(480, 270), 10.0)
    robot = Robot(cfg.robot, cfg.timing)
    rng = np.random.default_rng(0)
    t_render = t_dyn = t_coll = 0.0
    state = RobotState(position=np.array([5.0, 0.0, 1.5]))
    world.signed_distance(state.position[None])  # build the collision model outside the timing
    renderer.render(world, camera_matrix(state.position, 0.0))
    steps = 0
    t0 = time.perf_counter()
    reference = to_reference(sample_primitive(rng, 2.0), 0.0)
    while steps < args.steps:
        t = time.perf_counter()
        renderer.render(world, camera_matrix(state.position, state.yaw, state.pitch, state.roll))
        t_render += time.perf_counter() - t
        if steps % cfg.timing.horizon == 0:
            reference = to_reference(sample_primitive(rng, cfg.timing.v_max, state.pitch), state.yaw)
        t = time.perf_counter()
        path = robot.act(state, from_reference(reference, state.yaw))
        t_dyn += time.perf_counter() - t
        t = time.perf_counter()
        pos = np.stack([s.position for s in path[:: cfg.timing.substeps_per_frame]] + [path[-1].position])
        hit = collides(world, pos, cfg.robot.radius).any()
        t_coll += time.perf_counter() - t
        state = (
            RobotState(position=np.array([5.0 + rng.uniform(0, 40), rng.uniform(-20, 20), 1.5])) if hit else path[-1]
        )
        steps += 1
    total = time.perf_counter() - t0
    print(f"collected {steps} steps in a {args.preset} world at 480x270: {steps / total:.1f} steps/s")
    print(f"  render      {t_render / steps * 1e3:7.2f} ms/step ({t_render / total:5.1%})")
    print(
        f"  dynamics    {t_dyn / steps * 1e3:7.2f} ms/step ({t_dyn / total:5.1%}, "
        f"{cfg.timing.substeps_per_action} substeps)"
    )
    print(f"  collision   {t_coll / steps * 1e3:7.2f} ms/step ({t_coll / total:5.1%})")
    r = 2000
    states = rng.normal(size=(r, 6)).astype(np.float32)
    actions = rng.normal(size=(r, 4)).astype(np.float32)
    collided = np.zeros(r, bool)
    collided[-1] = True
    t = time.perf_counter()
    dp = episode_datapoints(states, actions, collided, horizon=15, v_max=2.0, rng=rng)
    dt = time.perf_counter() - t
    print(f"datapoints built: {len(dp) / dt:.0f}/s ({len(dp)} from one {r}-step episode)")
    renderer.close()
    oracle_and_alternatives(world, cfg, robot, rng)


def oracle_and_alternatives(world: World, cfg: CollectConfig, robot: Robot, rng: np.random.Generator) -> None:
    lib = PrimitiveLibrary()
    seqs = lib.sequences(1.5, cfg.timing.horizon)
    starts = [np.array([5.0 + rng.uniform(0, 140), rng.uniform(-20, 20), 1.5]) for _ in range(10)]
    times = (np.arange(1, cfg.timing.horizon * 3 + 1) / 3) * cfg.timing.action_dt
    clouds = [p + seqs[:, 0, None, :3] * times[None, :, None] for p in starts]  # (256, 45, 3) each
    exact = limited = 0.0
    for pts in clouds:
        flat = pts.reshape(-1, 3)
        t = time.perf_counter()
        a = world.signed_distance(flat) <= cfg.robot.radius
        exact += time.perf_counter() - t
        t = time.perf_counter()
        b = collides(world, flat, cfg.robot.radius)
        limited += time.perf_counter() - t
        assert np.array_equal(a | (flat[:, 2] <= cfg.robot.radius), b)
    n = len(clouds)
    print(
        f"oracle query ({seqs.shape[0]} x 45 points): exact {exact / n * 1e3:.1f} ms, "
        f"limited to the radius {limited / n * 1e3:.1f} ms ({exact / limited:.1f}x), same answers"
    )
    for k in (4, 16):
        alt = replace(cfg, alternatives=k)
        t = time.perf_counter()
        for p in starts:
            alternatives(world, robot, RobotState(position=p, velocity=np.array([1.5, 0.0, 0.0])), alt, rng)
        print(f"alternatives: K = {k} flown and checked in {(time.perf_counter() - t) / n * 1e3:.1f} ms per step")


if __name__ == "__main__":
    main()
