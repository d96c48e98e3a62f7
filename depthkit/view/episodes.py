"""Collision episodes in Rerun: the world, the vehicle's 3-D path, the held primitive, the
collision point, and the depth frames where the camera was, on one timeline per step.

Per episode shard ``episodes/<id>``: ``world`` (the obstacles, rebuilt from the world config
kept in the shard) and per episode ``ep<NNN>``: ``trajectory`` (the whole path) and
``collision`` (where it ended in a crash), both static, and on the ``step`` timeline
``vehicle`` (where it is), ``primitive`` (the reference velocity held for the horizon) and
``camera`` (posed in the world, so its ``depth`` image becomes a point cloud among the
obstacles).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from depthkit.sim.poses import camera_matrix
from depthkit.store.shard import Shard
from depthkit.store.store import Store
from depthkit.vehicle.dynamics import Timing
from depthkit.view.errors import ViewError
from depthkit.view.rrd import camera, parse_frames, require_rerun
from depthkit.view.world import log_world

__all__ = ["episode_frame_count", "episode_numbers", "log_episodes"]

PATH_COLOR = (30, 90, 220)
PRIMITIVE_COLOR = (0, 200, 120)
CRASH_COLOR = (220, 0, 0)


def episode_numbers(spec: str, available: np.ndarray) -> list[int]:
    """The episodes a ``--episodes`` value picks (``all``, ``START:STOP`` or one number) among `available`."""
    have = sorted(int(e) for e in np.unique(available))
    if spec.strip().lower() == "all":
        return have
    top = (max(have) + 1) if have else 0
    picked = parse_frames(spec, top, "--episodes")
    return [e for e in picked if e in set(have)]


def episode_frame_count(shard: Shard, episodes: str, frames: str | None = None) -> int:
    """How many frames `log_episodes` logs of `shard` (a progress bar's total)."""
    numbers = shard.read(["episode"])["episode"]
    return sum(len(parse_frames(frames, int((numbers == e).sum()))) for e in episode_numbers(episodes, numbers))


def _timing(shard: Shard) -> Timing:
    t = shard.extra.get("config", {}).get("collect", {}).get("timing")
    return Timing(**t) if isinstance(t, dict) else Timing()


def log_episodes(rec: Any, store: Store, shard: Shard, episodes: str, frames: str | None = None) -> dict[str, int]:
    """Log the chosen episodes of one episode shard; returns frames logged per episode entity."""
    rr = require_rerun()
    base = f"{shard.root}/{shard.id}"
    meta = store.meta
    steps = shard.read(["episode", "step", "position", "yaw", "state", "reference", "collided", "timestamp_ns"])
    chosen = episode_numbers(episodes, steps["episode"])
    if not chosen:
        raise ViewError(f"{store.path}/{base}: no episode matches --episodes {episodes!r}")
    rec.log("episodes", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    world_cfg = shard.extra.get("config", {}).get("world")
    if isinstance(world_cfg, dict):
        from depthkit.sim.world import WorldConfig, generate_world

        log_world(rec, f"{base}/world", generate_world(WorldConfig.from_dict(world_cfg), name=shard.sequence))
    timing = _timing(shard)
    reach = timing.horizon * timing.action_dt
    pinhole = camera(shard.intrinsics, meta.width, meta.height)
    meter = 1.0 / meta.depth_unit_m
    out: dict[str, int] = {}
    for e in chosen:
        rows = np.flatnonzero(steps["episode"] == e)
        rows = rows[list(parse_frames(frames, len(rows)))]
        if not rows.size:
            continue
        ent = f"{base}/ep{e:03d}"
        pos = steps["position"][rows].astype(np.float64)
        rec.log(f"{ent}/trajectory", rr.LineStrips3D([pos], colors=[PATH_COLOR], radii=0.03), static=True)
        if bool(steps["collided"][rows[-1]]):
            rec.log(
                f"{ent}/collision",
                rr.Points3D([pos[-1]], colors=[CRASH_COLOR], radii=0.15, labels=["collision"]),
                static=True,
            )
        rec.log(f"{ent}/camera", pinhole, static=True)
        depth = shard.read(["depth"], int(rows[0]), int(rows[-1]) + 1)["depth"]
        t0 = int(steps["timestamp_ns"][rows[0]])
        for r in rows.tolist():
            p = steps["position"][r].astype(np.float64)
            state = steps["state"][r]
            rec.set_time("step", sequence=int(steps["step"][r]))
            rec.set_time("frame", sequence=r)
            rec.set_time("sensor_time", duration=np.timedelta64(int(steps["timestamp_ns"][r]) - t0, "ns"))
            rec.log(f"{ent}/vehicle", rr.Points3D([p], colors=[PATH_COLOR], radii=0.3))
            v = np.asarray(steps["reference"][r][:3], np.float64)
            rec.log(f"{ent}/primitive", rr.LineStrips3D([[p, p + v * reach]], colors=[PRIMITIVE_COLOR], radii=0.04))
            m = camera_matrix(p, float(steps["yaw"][r]), float(state[5]), float(state[4]))
            rec.log(f"{ent}/camera", rr.Transform3D(translation=m[:3, 3], mat3x3=m[:3, :3]))
            rec.log(
                f"{ent}/camera/depth",
                rr.DepthImage(depth[r - int(rows[0])], meter=meter, depth_range=(0.0, meta.max_depth_m * meter)),
            )
        out[ent] = len(rows)
    return out
