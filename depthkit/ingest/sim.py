"""``depthkit ingest sim``: render procedural worlds into a store, one shard per world.

Each world is generated from its own config (preset radii, sizes, a seed derived from the
run's seed and the world's index); the shard's source sha256 is the hash of that config
together with the frame settings, so re-running with the same arguments finds the shards
already there and skips them. Frames are taken along a collision-free flight through the
world; the objects table lists, per frame, every instance with visible (valid) pixels.
Everything is checked, and an OpenGL context made, before anything is written.

Each world is one task (`SimWorld`, `ingest_world`): in this process one after another,
or with ``--workers``/``--scheduler`` on Dask (`depthkit.cluster`); a world's frames
depend only on its config, so the shards are the same bytes either way.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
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
from depthkit.store import ShardWriter, Source, Store, StoreMeta, create_store, open_store, writable_store
from depthkit.store import format as fmt
from depthkit.store.ids import config_sha256, shard_id_for
from depthkit.vehicle.camera import HFOV_DEG

__all__ = ["HFOV_DEG", "SimSettings", "SimWorld", "ingest_sim", "ingest_world", "sim_worlds", "world_configs"]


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


@dataclass(frozen=True)
class SimWorld:
    """One world of a run: everything a task needs to render it into the store at `store`."""

    store: str
    index: int
    name: str
    config: WorldConfig
    full: dict[str, Any]  # the config the shard's source sha256 hashes
    shard_id: str
    uri: str
    settings: SimSettings
    meta: StoreMeta
    backend: str = "egl"
    replace: bool = False
    storage_options: dict[str, Any] | None = field(default=None, compare=False)


def _open_target(store: Store | str | os.PathLike[str], storage_options: dict[str, Any] | None) -> Store | str:
    target: Store | str = store if isinstance(store, Store) else str(store)
    if isinstance(target, str):
        with contextlib.suppress(StoreNotFoundError):
            target = open_store(target, "a", storage_options)
    if isinstance(target, Store):
        target.require_writable()
    return target


def sim_worlds(
    store: Store | str,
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
    storage_options: dict[str, Any] | None = None,
) -> list[SimWorld]:
    """The worlds of a run, checked; `store` an open store, or the path of one yet to be made."""
    if frames_per_world <= 0:
        raise IngestError(f"--frames-per-world must be positive, got {frames_per_world}")
    if pose_mode not in ("path", "random"):
        raise IngestError(f"unknown pose mode {pose_mode!r} (choose path or random)")
    configs = world_configs(preset, worlds, seed, **(world_overrides or {}))
    settings = SimSettings(frames_per_world=frames_per_world, sensor_noise=sensor_noise, pose_mode=pose_mode)
    meta = (
        store.meta
        if isinstance(store, Store)
        else StoreMeta(fmt.DEFAULT_HEIGHT, fmt.DEFAULT_WIDTH, fmt.DEFAULT_DEPTH_UNIT_M, fmt.DEFAULT_MAX_DEPTH_M)
    )
    path = store.path if isinstance(store, Store) else store
    out = []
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
        uri = f"depthkit:sim/{preset}?seed={seed}&world={index}"
        out.append(
            SimWorld(
                path,
                index,
                name,
                cfg,
                full,
                shard_id_for("sim", name, sha),
                uri,
                settings,
                meta,
                backend,
                replace,
                storage_options,
            )
        )
    return out


def _renderer(meta: StoreMeta, backend: str) -> Renderer:
    intr = Intrinsics.from_fov(meta.width, meta.height, HFOV_DEG)
    try:
        return Renderer(meta.width, meta.height, intr, meta.max_depth_m, backend=backend)
    except InputError as exc:
        raise IngestError(str(exc)) from None


def _render_world(
    store: Store, task: SimWorld, renderer: Renderer, on_frame: Callable[[], None] | None = None
) -> dict[str, Any]:
    """Render one world into one shard and commit it; its summary."""
    cfg, settings, meta = task.config, task.settings, store.meta
    intr = Intrinsics.from_fov(meta.width, meta.height, HFOV_DEG)
    if task.shard_id in store.shard_ids() and not task.replace:
        return {"shard": task.shard_id, "frames": 0, "skipped": True}
    world = generate_world(cfg, name=task.name)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, settings.frames_per_world]))
    try:
        poses = sample_poses(
            world, settings.frames_per_world, rng, mode=settings.pose_mode, clearance_m=settings.clearance_m
        )
    except ValueError as exc:
        raise IngestError(str(exc)) from None
    thin_ids = [o.instance for o in world.objects if o.thin]
    source = Source("sim", task.uri, config_sha256(task.full))
    extra = {"config": task.full, "world": task.name, "n_objects": len(world.objects)}
    with ShardWriter(
        store, task.shard_id, source=source, sequence=task.name, intrinsics=intr, replace=task.replace, extra=extra
    ) as writer:
        for pose in poses:
            depth, ids = renderer.render(world, pose.matrix)
            valid = np.ones(depth.shape, dtype=bool)
            if settings.sensor_noise:
                depth, valid = apply_sensor_noise(depth, ids, intr.fx, thin_ids, rng, meta.max_depth_m)
            frame = writer.append(depth, timestamp_ns=round(pose.time_s * 1e9), valid=valid, instances=ids)
            for inst, pixels in _frame_objects(world, ids, valid):
                o = world.object(inst)
                writer.add_object(frame, inst, pixels=pixels, width_m=o.width_m, thin=o.thin, label=o.label)
            if on_frame is not None:
                on_frame()
        writer.commit()
    return {"shard": task.shard_id, "frames": len(poses), "skipped": False}


def ingest_world(task: SimWorld) -> dict[str, Any]:
    """One world as a task where it is scheduled: its own store handle and OpenGL context."""
    store = writable_store(task.store, task.meta, task.storage_options)
    with _renderer(store.meta, task.backend) as renderer:
        return _render_world(store, task, renderer)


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
    storage_options: dict[str, Any] | None = None,
) -> list[str]:
    """Render `worlds` worlds of `frames_per_world` frames each into `store`; returns their shard ids.

    `store` is an open store or a path, created (default size) only once every argument has
    been checked and an OpenGL context made, so bad input leaves no trace.
    """
    target = _open_target(store, storage_options)
    tasks = sim_worlds(
        target,
        preset,
        worlds,
        frames_per_world,
        seed,
        sensor_noise,
        backend,
        replace=replace,
        pose_mode=pose_mode,
        world_overrides=world_overrides,
    )
    renderer = _renderer(tasks[0].meta, backend)
    if not isinstance(target, Store):
        try:
            target = create_store(target, exist_ok=True, storage_options=storage_options)
        except BaseException:
            renderer.close()
            raise
    done: list[str] = []
    with renderer, make_progress() as progress:
        total = progress.add_task(f"sim {preset}", total=len(tasks) * frames_per_world, rate="")
        start, rendered = time.perf_counter(), 0

        def step() -> None:
            nonlocal rendered
            rendered += 1
            progress.advance(total)
            progress.update(total, rate=f"{rendered / (time.perf_counter() - start):.0f} frames/s")

        for task in tasks:
            summary = _render_world(target, task, renderer, step)
            if summary["skipped"]:
                progress.advance(total, frames_per_world)
            done.append(task.shard_id)
            if on_shard is not None and not summary["skipped"]:
                on_shard(task.shard_id)
    return done
