"""``depthkit ingest sim``: render procedural worlds into a store, one shard per world.

Each world is generated from its own config (preset radii, sizes, a seed derived from the
run's seed and the world's index); the shard's source sha256 is the hash of that config
together with the frame settings, so re-running with the same arguments finds the shards
already there and skips them. Frames are taken along a collision-free flight through the
world; the objects table lists, per frame, every instance with visible (valid) pixels.
Everything is checked, and an OpenGL context made, before anything is written.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from depthkit.errors import InputError, StoreNotFoundError
from depthkit.geometry import Intrinsics
from depthkit.ingest.errors import IngestError
from depthkit.progress import make_progress
from depthkit.sim.noise import apply_sensor_noise
from depthkit.sim.poses import PoseMode, sample_poses
from depthkit.sim.render import Renderer
from depthkit.sim.world import PRESETS, World, WorldConfig, generate_world
from depthkit.store import ShardWriter, Source, Store, StoreMeta, create_store, open_store
from depthkit.store import format as fmt
from depthkit.store.ids import config_sha256, shard_id_for
from depthkit.vehicle.camera import HFOV_DEG

__all__ = ["HFOV_DEG", "SimSettings", "ingest_sim", "world_configs"]


@dataclass(frozen=True)
class SimSettings:
    frames_per_world: int = 64
    sensor_noise: bool = False
    pose_mode: PoseMode = "path"
    clearance_m: float = 0.6

    def to_dict(self) -> dict[str, Any]:
        return {
            "frames_per_world": self.frames_per_world,
            "sensor_noise": self.sensor_noise,
            "pose_mode": self.pose_mode,
            "clearance_m": self.clearance_m,
        }


def world_configs(preset: str, worlds: int, seed: int, **overrides: Any) -> list[WorldConfig]:
    """The config of each world of a run; raises IngestError for sizes that make no world."""
    if preset not in PRESETS:
        raise IngestError(f"unknown preset {preset!r} (choose from {', '.join(PRESETS)})")
    if worlds <= 0:
        raise IngestError(f"--worlds must be positive, got {worlds}")
    if seed < 0:
        raise IngestError(f"--seed must be non-negative, got {seed}")
    configs = []
    for w in range(worlds):
        world_seed = int(np.random.SeedSequence([seed, w]).generate_state(1, dtype=np.uint32)[0])
        kw = {"radii": PRESETS[preset], **overrides}
        try:
            cfg = WorldConfig(preset=preset, seed=world_seed, **kw)
            cfg.validate()
        except (TypeError, ValueError) as exc:
            raise IngestError(f"world config: {exc}") from None
        configs.append(cfg)
    return configs


def _frame_objects(world: World, ids: np.ndarray, valid: np.ndarray) -> list[tuple[int, int]]:
    counts = np.bincount(ids[valid].ravel(), minlength=len(world.objects) + 1)
    return [(int(i), int(counts[i])) for i in np.flatnonzero(counts) if i > 0]


def ingest_sim(
    store: Store | str | os.PathLike[str],
    preset: str = "medium",
    worlds: int = 1,
    frames_per_world: int = 64,
    seed: int = 0,
    sensor_noise: bool = False,
    backend: str = "egl",
    *,
    replace: bool = False,
    pose_mode: PoseMode = "path",
    world_overrides: dict[str, Any] | None = None,
    on_shard: Callable[[str], None] | None = None,
) -> list[str]:
    """Render `worlds` worlds of `frames_per_world` frames each into `store`; returns their shard ids.

    `store` is an open store or a path, created (default size) only once every argument has
    been checked and an OpenGL context made, so bad input leaves no trace.
    """
    target: Store | str = store if isinstance(store, Store) else str(store)
    if isinstance(target, str):
        with contextlib.suppress(StoreNotFoundError):
            target = open_store(target, "a")
    if isinstance(target, Store):
        target.require_writable()
    if frames_per_world <= 0:
        raise IngestError(f"--frames-per-world must be positive, got {frames_per_world}")
    if pose_mode not in ("path", "random"):
        raise IngestError(f"unknown pose mode {pose_mode!r} (choose path or random)")
    configs = world_configs(preset, worlds, seed, **(world_overrides or {}))
    settings = SimSettings(frames_per_world=frames_per_world, sensor_noise=sensor_noise, pose_mode=pose_mode)
    meta = (
        target.meta
        if isinstance(target, Store)
        else StoreMeta(fmt.DEFAULT_HEIGHT, fmt.DEFAULT_WIDTH, fmt.DEFAULT_DEPTH_UNIT_M, fmt.DEFAULT_MAX_DEPTH_M)
    )
    intr = Intrinsics.from_fov(meta.width, meta.height, HFOV_DEG)
    try:
        renderer = Renderer(meta.width, meta.height, intr, meta.max_depth_m, backend=backend)
    except InputError as exc:
        raise IngestError(str(exc)) from None
    if not isinstance(target, Store):
        try:
            target = create_store(target, exist_ok=True)
        except BaseException:
            renderer.close()
            raise
    store = target
    meta = store.meta
    done: list[str] = []
    existing = set(store.shard_ids())
    with renderer, make_progress() as progress:
        total = progress.add_task(f"sim {preset}", total=len(configs) * frames_per_world, rate="")
        start, rendered = time.perf_counter(), 0
        for index, cfg in enumerate(configs):
            name = f"{preset}-{seed}-{index:03d}"
            full = {
                "generator": "depthkit.sim",
                "world": cfg.to_dict(),
                "render": {
                    "height": meta.height,
                    "width": meta.width,
                    "hfov_deg": HFOV_DEG,
                    "max_depth_m": meta.max_depth_m,
                    "depth_unit_m": meta.depth_unit_m,
                },
                **settings.to_dict(),
            }
            sha = config_sha256(full)
            shard_id = shard_id_for("sim", name, sha)
            if shard_id in existing and not replace:
                progress.advance(total, frames_per_world)
                done.append(shard_id)
                continue
            world = generate_world(cfg, name=name)
            rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, frames_per_world]))
            try:
                poses = sample_poses(world, frames_per_world, rng, mode=pose_mode, clearance_m=settings.clearance_m)
            except ValueError as exc:
                raise IngestError(str(exc)) from None
            thin_ids = [o.instance for o in world.objects if o.thin]
            source = Source("sim", f"depthkit:sim/{preset}?seed={seed}&world={index}", sha)
            extra = {"config": full, "world": name, "n_objects": len(world.objects)}
            with ShardWriter(
                store, shard_id, source=source, sequence=name, intrinsics=intr, replace=replace, extra=extra
            ) as writer:
                for pose in poses:
                    depth, ids = renderer.render(world, pose.matrix)
                    valid = np.ones(depth.shape, dtype=bool)
                    if sensor_noise:
                        depth, valid = apply_sensor_noise(depth, ids, intr.fx, thin_ids, rng, meta.max_depth_m)
                    frame = writer.append(depth, timestamp_ns=round(pose.time_s * 1e9), valid=valid, instances=ids)
                    for inst, pixels in _frame_objects(world, ids, valid):
                        o = world.object(inst)
                        writer.add_object(frame, inst, pixels=pixels, width_m=o.width_m, thin=o.thin, label=o.label)
                    progress.advance(total)
                    rendered += 1
                    progress.update(total, rate=f"{rendered / (time.perf_counter() - start):.0f} frames/s")
                writer.commit()
            done.append(shard_id)
            if on_shard is not None:
                on_shard(shard_id)
    return done
