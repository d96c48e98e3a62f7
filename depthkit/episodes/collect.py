"""Flying random motion primitives through simulated worlds until a collision or a timeout.

Each step renders what the camera saw when the action was chosen, records the partial
state, the executed action and whether the robot hit something during the step. One
episode shard per world (``episodes/<id>`` in the store, committed atomically like frame
shards); a new world every `episodes_per_world` episodes. The world config and each
episode's seed are kept in the shard, so any episode can be replayed bit for bit.

Two options make the data look more like what a planner meets in flight. A `policy`
(e.g. `depthkit.navigation.policy.planner_policy`, the planner itself with random
primitives mixed in) chooses the actions instead of random primitives, so the states are
those of goal-directed flight. And with ``alternatives = K`` every step also records K random
primitives flown from the same state with the same dynamics, held for the horizon, and the
step at which each would first have collided (``alt_reference`` (n, K, 4), ``alt_first_hit``
(n, K), T when it stays clear): what would have happened, for the same image, had the robot
chosen otherwise. In simulation that is exact, and it gives the CPN many contrasting
sequences per rendered image instead of one.

Each world is one unit (`CollectWorld`, `collect_world`): here one after another, or as a
Dask task (`depthkit.cluster`); a world's episodes depend only on the run's seed and the
world's index, so the shards are the same bytes either way.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from depthkit.episodes.errors import EpisodeError
from depthkit.geometry import Intrinsics
from depthkit.progress import make_progress
from depthkit.sim.poses import camera_matrix
from depthkit.sim.render import Renderer
from depthkit.sim.world import PRESETS, World, generate_world, preset_config
from depthkit.store import ShardWriter, Source, writable_store
from depthkit.store import format as fmt
from depthkit.store.ids import config_sha256, shard_id_for
from depthkit.store.store import Store, StoreMeta
from depthkit.vehicle.camera import HFOV_DEG, camera_intrinsics
from depthkit.vehicle.collision import collides, fly_step
from depthkit.vehicle.dynamics import Robot, RobotConfig, RobotState, Timing
from depthkit.vehicle.primitives import from_reference, random_reference, to_reference

__all__ = [
    "CollectConfig",
    "CollectWorld",
    "EpisodeRecord",
    "Policy",
    "PolicyFactory",
    "PolicyMaker",
    "alternatives",
    "collect_episodes",
    "collect_world",
    "collect_worlds",
    "fly_episode",
]

# policy(step, state, depth just rendered) -> the action to fly (vehicle frame)
Policy = Callable[[int, RobotState, np.ndarray], np.ndarray]
# a fresh policy for each episode, in its world, with the episode's generator
PolicyFactory = Callable[[World, np.random.Generator], Policy]
# makes a run's policy factory where a task runs, from the run's config and the task's store
PolicyMaker = Callable[["CollectConfig", Store], PolicyFactory]


@dataclass(frozen=True)
class CollectConfig:
    preset: str = "dense"
    episodes: int = 20
    seed: int = 0
    timeout_s: float = 30.0
    episodes_per_world: int = 20
    flight_height_m: tuple[float, float] = (0.8, 3.0)
    start_clearance_m: float = 1.0
    ceiling_m: float | None = None
    timing: Timing = field(default_factory=Timing)
    robot: RobotConfig = field(default_factory=RobotConfig)
    hfov_deg: float = HFOV_DEG
    heading_deg: float = 180.0  # start yaw uniform in ±heading_deg around +x
    alternatives: int = 0  # counterfactual primitives recorded per step
    policy: str = "random"  # what chose the actions: "random" primitives or a described policy

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise EpisodeError(f"unknown preset {self.preset!r} (choose from {', '.join(PRESETS)})")
        if self.episodes < 1 or self.episodes_per_world < 1:
            raise EpisodeError(f"--episodes must be at least 1, got {self.episodes}")
        if not 0 < self.timeout_s < np.inf:  # NaN fails too
            raise EpisodeError(f"--timeout must be positive and finite, got {self.timeout_s}")
        if not 0 <= self.heading_deg <= 180:
            raise EpisodeError(f"--heading must be between 0 and 180 degrees, got {self.heading_deg}")
        if self.alternatives < 0:
            raise EpisodeError(f"--alternatives must be 0 or more, got {self.alternatives}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["flight_height_m"] = list(self.flight_height_m)
        return d

    def intrinsics(self, width: int, height: int) -> Intrinsics:
        """The camera episodes are rendered with, at the store's `width` x `height`."""
        return camera_intrinsics(width, height, self.hfov_deg)


@dataclass
class EpisodeRecord:
    states: list[RobotState]
    partial: list[np.ndarray]
    actions: list[np.ndarray]  # per step, relative to that step's vehicle frame and yaw
    references: list[np.ndarray]  # per step, [v_ref in the world frame, yaw target]
    collided: list[bool]
    depth: list[np.ndarray]
    ids: list[np.ndarray]
    end: str  # "collision" or "timeout"
    alt_references: list[np.ndarray] = field(default_factory=list)  # per step (K, 4)
    alt_first_hit: list[np.ndarray] = field(default_factory=list)  # per step (K,), horizon when clear

    def __len__(self) -> int:
        return len(self.actions)


def _start_state(world: World, cfg: CollectConfig, rng: np.random.Generator) -> RobotState:
    lo, hi = np.asarray(world.bounds[0]), np.asarray(world.bounds[1])
    for _ in range(500):
        p = np.array(
            [rng.uniform(lo[0] + 2, hi[0] - 2), rng.uniform(lo[1] + 2, hi[1] - 2), rng.uniform(*cfg.flight_height_m)]
        )
        if world.signed_distance(p[None])[0] > cfg.start_clearance_m + cfg.robot.radius:
            return RobotState(position=p, yaw=float(np.radians(rng.uniform(-1, 1) * cfg.heading_deg)))
    raise EpisodeError(
        f"world {world.name}: no collision-free start with {cfg.start_clearance_m} m clearance "
        f"for a robot of radius {cfg.robot.radius} m"
    )


def fly_episode(
    world: World,
    render: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    cfg: CollectConfig,
    rng: np.random.Generator,
    start: RobotState | None = None,
    policy: Policy | None = None,
) -> EpisodeRecord:
    """One episode; `policy(step, state, depth)` overrides the random primitives."""
    robot = Robot(cfg.robot, cfg.timing)
    t = cfg.timing
    state = start if start is not None else _start_state(world, cfg, rng)
    max_steps = max(1, round(cfg.timeout_s / t.action_dt))
    rec = EpisodeRecord([], [], [], [], [], [], [], "timeout")
    reference = np.zeros(4)
    alt_rng = rng.spawn(1)[0] if cfg.alternatives else rng  # its own stream: the flight stays as without them
    for step in range(max_steps):
        depth, ids = render(camera_matrix(state.position, state.yaw, state.pitch, state.roll))
        if policy is not None:
            reference = to_reference(np.asarray(policy(step, state, depth), np.float32), state.yaw)
        elif step % t.horizon == 0:  # a new primitive, held in the world frame for T steps
            reference = random_reference(rng, t.v_max, state, cfg.hfov_deg)
        action = from_reference(reference, state.yaw)
        path, hit_at = fly_step(world, robot, state, action, cfg.ceiling_m)
        hit = hit_at is not None
        rec.states.append(state)
        rec.partial.append(state.partial())
        rec.actions.append(action.copy())
        rec.references.append(reference.astype(np.float32))
        rec.collided.append(hit)
        rec.depth.append(depth)
        rec.ids.append(ids)
        if cfg.alternatives:
            refs, first = alternatives(world, robot, state, cfg, alt_rng)
            rec.alt_references.append(refs)
            rec.alt_first_hit.append(first)
        if hit:
            rec.end = "collision"
            break
        state = path[-1]
    return rec


def alternatives(
    world: World, robot: Robot, state: RobotState, cfg: CollectConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """`cfg.alternatives` random primitives from `state`: references (K, 4) and first collision steps (K,)."""
    t = cfg.timing
    refs = np.stack([random_reference(rng, t.v_max, state, cfg.hfov_deg) for _ in range(cfg.alternatives)])
    pos = robot.rollout_positions(state, refs, t.horizon)  # (K, T, C, 3)
    hit = np.any(collides(world, pos.reshape(-1, 3), cfg.robot.radius, cfg.ceiling_m).reshape(pos.shape[:3]), axis=-1)
    first = np.where(hit.any(1), hit.argmax(1), t.horizon).astype(np.int16)
    return refs.astype(np.float32), first


@dataclass(frozen=True)
class CollectWorld:
    """World `index` of a collection run, to be flown and committed wherever it runs.

    `policy` makes the policy a task flies, from the run's config and the task's store
    (`depthkit.navigation.policy.planner_policy_maker`: picklable, so each worker builds its
    own planner); None flies random primitives."""

    store: str
    cfg: CollectConfig
    index: int
    meta: StoreMeta
    backend: str = "egl"
    replace: bool = False
    policy: PolicyMaker | None = None
    storage_options: dict[str, Any] | None = field(default=None, compare=False)


def collect_worlds(
    store: Store,
    cfg: CollectConfig,
    *,
    backend: str = "egl",
    replace: bool = False,
    policy: PolicyMaker | None = None,
    storage_options: dict[str, Any] | None = None,
) -> list[CollectWorld]:
    """The worlds of a run, one task each (`cfg.episodes_per_world` episodes, the last fewer)."""
    store.require_writable()
    n_worlds = -(-cfg.episodes // cfg.episodes_per_world)
    return [
        CollectWorld(store.path, cfg, w, store.meta, backend, replace, policy, storage_options) for w in range(n_worlds)
    ]


def _collect_world(
    store: Store,
    cfg: CollectConfig,
    w: int,
    renderer: Renderer,
    *,
    replace: bool,
    policy: PolicyFactory | None,
    say: Callable[[str], None] | None = None,
    advance: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Fly world `w`'s episodes into one episode shard and commit it; its summary."""
    intr = cfg.intrinsics(store.meta.width, store.meta.height)
    n_here = min(cfg.episodes_per_world, cfg.episodes - w * cfg.episodes_per_world)
    world_cfg = preset_config(cfg.preset, seed=cfg.seed * 1000 + w)
    world = generate_world(world_cfg, name=f"{cfg.preset}-{cfg.seed}-{w}")
    config = {"collect": cfg.to_dict(), "world": world_cfg.to_dict(), "world_index": w}
    sha = config_sha256(config)
    shard_id = shard_id_for("sim", f"episodes-{world.name}", sha)
    if shard_id in store.shard_ids(fmt.EPISODES) and not replace:
        if say:
            say(f"{shard_id}: already collected (use --replace)")
        return {"shard": shard_id, "episodes": n_here, "steps": 0, "collisions": 0, "skipped": True}
    seeds = [int(s) for s in np.random.SeedSequence([cfg.seed, w]).generate_state(n_here)]
    lengths, ends = [], []
    with ShardWriter(
        store,
        shard_id,
        source=Source("sim", f"depthkit:episodes/{world.name}", sha),
        sequence=world.name,
        intrinsics=intr,
        replace=replace,
        root=fmt.EPISODES,
        extra={"config": config, "episode_seeds": seeds},
    ) as writer:
        for e, seed in enumerate(seeds):

            def render_pose(pose: np.ndarray, wld: World = world) -> tuple[np.ndarray, np.ndarray]:
                return renderer.render(wld, pose)

            rng = np.random.default_rng(seed)
            rec = fly_episode(world, render_pose, cfg, rng, policy=policy(world, rng) if policy else None)
            _require_finite(rec, f"{store.path}/{fmt.EPISODES}/{shard_id}: episode {e}", cfg)
            for k in range(len(rec)):
                s = rec.states[k]
                extra_step = (
                    {"alt_reference": rec.alt_references[k], "alt_first_hit": rec.alt_first_hit[k]}
                    if cfg.alternatives
                    else {}
                )
                frame = writer.append(
                    rec.depth[k],
                    timestamp_ns=round(k * cfg.timing.action_dt * 1e9),
                    instances=rec.ids[k],
                    step={
                        "state": rec.partial[k],
                        "action": rec.actions[k],
                        "reference": rec.references[k],
                        "collided": np.bool_(rec.collided[k]),
                        "episode": np.int32(e),
                        "step": np.int32(k),
                        "position": s.position.astype(np.float32),
                        "yaw": np.float32(s.yaw),
                    }
                    | extra_step,
                )
                present, counts = np.unique(rec.ids[k], return_counts=True)
                for inst, cnt in zip(present, counts, strict=True):
                    if inst == 0:
                        continue
                    obj = world.object(int(inst))
                    writer.add_object(
                        frame,
                        int(inst),
                        pixels=int(cnt),
                        width_m=obj.width_m,
                        thin=obj.thin,
                        label=obj.label,
                    )
            lengths.append(len(rec))
            ends.append(rec.end)
            if advance is not None:
                advance()
        writer.set_extra(episodes={"lengths": lengths, "ends": ends})
        writer.commit()
    collisions = sum(end == "collision" for end in ends)
    return {"shard": shard_id, "episodes": n_here, "steps": sum(lengths), "collisions": collisions, "skipped": False}


def _require_finite(rec: EpisodeRecord, where: str, cfg: CollectConfig) -> None:
    """Refuse an episode whose flight left the numbers (an absurd --v-max): nothing is committed."""
    for k, (partial, state) in enumerate(zip(rec.partial, rec.states, strict=True)):
        if not (np.isfinite(partial).all() and np.isfinite(state.position).all() and np.isfinite(state.yaw)):
            raise EpisodeError(
                f"{where}: the state became NaN or inf at step {k} (--v-max {cfg.timing.v_max} m/s); nothing written"
            )


def collect_world(task: CollectWorld) -> dict[str, Any]:
    """One world as a task where it is scheduled: its own store handle, renderer and policy."""
    store = writable_store(task.store, task.meta, task.storage_options)
    policy = task.policy(task.cfg, store) if task.policy is not None else None
    meta = store.meta
    intr = task.cfg.intrinsics(meta.width, meta.height)
    with Renderer(meta.width, meta.height, intr, meta.max_depth_m, backend=task.backend) as renderer:
        return _collect_world(store, task.cfg, task.index, renderer, replace=task.replace, policy=policy)


def collect_episodes(
    store: Store,
    cfg: CollectConfig,
    *,
    backend: str = "egl",
    replace: bool = False,
    say: Callable[[str], None] | None = None,
    policy: PolicyFactory | None = None,
) -> list[str]:
    """Collect `cfg.episodes` episodes into episode shards; returns their ids.

    `policy` makes each episode's policy (random primitives without one); describe it in
    `cfg.policy`, which is kept with the shard and is part of its identity.
    """
    store.require_writable()
    meta = store.meta
    intr = cfg.intrinsics(meta.width, meta.height)
    n_worlds = -(-cfg.episodes // cfg.episodes_per_world)
    ids: list[str] = []
    renderer = Renderer(meta.width, meta.height, intr, meta.max_depth_m, backend=backend)
    try:
        with make_progress() as progress:
            task = progress.add_task("episodes", total=cfg.episodes, rate="")
            for w in range(n_worlds):
                summary = _collect_world(
                    store,
                    cfg,
                    w,
                    renderer,
                    replace=replace,
                    policy=policy,
                    say=say,
                    advance=lambda: progress.advance(task),
                )
                if summary["skipped"]:
                    progress.advance(task, summary["episodes"])
                ids.append(summary["shard"])
    finally:
        renderer.close()
    return ids
