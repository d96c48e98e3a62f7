"""``depthkit episodes collect | build | stats | plot``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from cli.common import (
    AT_LEAST_1,
    FRACTION,
    NON_NEGATIVE,
    SEED,
    SPEED,
    Bounds,
    SchedulerArg,
    StorageOptionArg,
    WorkersArg,
    add_command,
    parallel,
    run_batch,
    say,
    storage_options,
)

__all__ = ["register"]


def collect(
    store: Annotated[str, typer.Argument(help="Store path or URL (created when missing)")],
    preset: Annotated[str, typer.Option(help="sparse, medium or dense")] = "dense",
    episodes: Annotated[int, typer.Option(help="Number of episodes"), AT_LEAST_1] = 20,
    seed: Annotated[int, typer.Option(help="Seed"), SEED] = 0,
    timeout: Annotated[float, typer.Option(help="Episode time limit (s)"), Bounds(0, 86400, low_open=True)] = 30.0,
    horizon: Annotated[int, typer.Option(help="Action steps T per sequence"), Bounds(1, 1000)] = 15,
    v_max: Annotated[float, typer.Option(help="Top speed (m/s)"), SPEED] = 2.0,
    radius: Annotated[float, typer.Option(help="Robot collision radius (m)"), Bounds(0, 10, low_open=True)] = 0.3,
    per_world: Annotated[int, typer.Option(help="Episodes per world"), AT_LEAST_1] = 20,
    heading: Annotated[
        float, typer.Option(help="Start heading within ± this many degrees of +x"), Bounds(0, 180)
    ] = 180.0,
    alternatives: Annotated[
        int,
        typer.Option(help="Random primitives also flown from each step's state (counterfactual labels)"),
        Bounds(0, 1000),
    ] = 0,
    planner: Annotated[
        str | None,
        typer.Option(help="Fly the planner instead of random primitives, scored by 'oracle' (the world) or a CPN"),
    ] = None,
    vae: Annotated[str | None, typer.Option(help="seVAE checkpoint for a --planner CPN that reads latents")] = None,
    explore: Annotated[
        float, typer.Option(help="With --planner: chance a horizon-long block is random"), Bounds(0, 1)
    ] = 0.25,
    speed: Annotated[float, typer.Option(help="With --planner: commanded speed (m/s)"), SPEED] = 1.5,
    backend: Annotated[str, typer.Option(help="egl or osmesa")] = "egl",
    replace: Annotated[bool, typer.Option(help="Collect again what exists")] = False,
    storage_option: StorageOptionArg = None,
    workers: WorkersArg = None,
    scheduler: SchedulerArg = None,
) -> None:
    """Fly random motion primitives (or the planner) until collision or timeout, recording what the camera saw."""
    from depthkit.episodes.collect import CollectConfig, collect_episodes
    from depthkit.vehicle.dynamics import RobotConfig, Timing

    policy_cfg = None
    if planner is not None:
        from depthkit.episodes.errors import EpisodeError
        from depthkit.navigation.policy import PolicyConfig

        policy_cfg = PolicyConfig(scorer=planner, vae=vae, explore=explore, speed=speed)
        for ckpt in (planner, vae):
            if ckpt not in (None, "oracle") and not Path(ckpt).is_file():
                raise EpisodeError(f"{ckpt}: no such checkpoint")
    cfg = CollectConfig(
        preset=preset,
        episodes=episodes,
        seed=seed,
        timeout_s=timeout,
        episodes_per_world=per_world,
        timing=Timing(horizon=horizon, v_max=v_max),
        robot=RobotConfig(radius=radius),
        heading_deg=heading,
        alternatives=alternatives,
        policy=policy_cfg.describe() if policy_cfg else "random",
    )
    from depthkit.store import create_store  # zarr: only in the commands that open a store

    on_dask = parallel(workers, scheduler)  # the pair checked before the store is opened
    target = create_store(store, exist_ok=True, storage_options=storage_options(storage_option))
    if on_dask:
        from depthkit.episodes.collect import collect_world, collect_worlds
        from depthkit.navigation.policy import planner_policy_maker

        tasks = collect_worlds(
            target,
            cfg,
            backend=backend,
            replace=replace,
            policy=planner_policy_maker(policy_cfg) if policy_cfg is not None else None,
            storage_options=storage_options(storage_option),
        )
        outcomes = run_batch(
            collect_world,
            tasks,
            workers=workers,
            scheduler=scheduler,
            label=lambda t: f"world {t.index}",
            what="world",
            describe=lambda s: (
                f"{s['shard']} (already collected)"
                if s["skipped"]
                else f"{s['episodes']} episodes, {s['steps']} steps, {s['collisions']} collisions -> {s['shard']}"
            ),
        )
        ids = [o.summary["shard"] for o in outcomes if o.summary]
        say(f"{len(ids)} episode shard(s) in {store}: {', '.join(ids)}")
        return
    policy = None
    if policy_cfg is not None:
        from depthkit.navigation.policy import make_planner_policy

        policy = make_planner_policy(policy_cfg, cfg, target)
    ids = collect_episodes(target, cfg, backend=backend, replace=replace, say=say, policy=policy)
    say(f"{len(ids)} episode shard(s) in {store}: {', '.join(ids)}")


def build(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    flip: Annotated[bool, typer.Option(help="Add left-right mirrored datapoints")] = False,
    balance: Annotated[float | None, typer.Option(help="Replicate positives up to this ratio"), FRACTION] = None,
    out: Annotated[str, typer.Option(help="Name of the datapoint set")] = "default",
    pad: Annotated[
        str, typer.Option(help="Horizon padding after a crash: hold (the last action) or random (per step)")
    ] = "hold",
    seed: Annotated[int, typer.Option(help="Seed of the random padding"), SEED] = 0,
    storage_option: StorageOptionArg = None,
) -> None:
    """Build CPN datapoints (index, action sequences, labels) from the episodes."""
    from depthkit.episodes.build import build_datapoints
    from depthkit.store import open_store

    dp = build_datapoints(
        open_store(store, "a", storage_options(storage_option)),
        name=out,
        flip=flip,
        balance_ratio=balance,
        seed=seed,
        pad=pad,  # type: ignore[arg-type]  # checked by build_datapoints
    )
    say(f"datapoints {out!r}: {len(dp)} (positive ratio {dp.positive_ratio:.3f})")


def stats(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON")] = False,
    storage_option: StorageOptionArg = None,
) -> None:
    """Episodes, steps, collision rate, lengths, positive ratio."""
    from depthkit.episodes.build import episode_stats
    from depthkit.store import open_store

    s = episode_stats(open_store(store, storage_options=storage_options(storage_option)))
    if as_json:
        say(json.dumps(s, indent=2))
        return
    say(
        f"{s['episodes']} episodes in {s['episode_shards']} world(s), {s['steps']} steps, "
        f"collision rate {s['collision_rate']:.0%}, length {s['length_mean']} ({s['length_min']}..{s['length_max']})"
    )
    for name, d in s["datapoint_sets"].items():
        say(f"  datapoints {name!r}: {d['datapoints']}, positive ratio {d['positive_ratio']:.3f}, T = {d['horizon']}")


def plot(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    out: Annotated[Path, typer.Argument(help="PNG to write")],
    episode: Annotated[int, typer.Option(help="Episode number within the world"), NON_NEGATIVE] = 0,
    shard: Annotated[str | None, typer.Option(help="Episode shard (world); default the first")] = None,
    storage_option: StorageOptionArg = None,
) -> None:
    """Top-down map with the trajectory, the collision point and camera frames."""
    from depthkit.episodes.plot import plot_episode
    from depthkit.store import open_store

    s = open_store(store, storage_options=storage_options(storage_option))
    say(f"wrote {plot_episode(s, out, shard_id=shard, episode=episode)}")


def register(app: typer.Typer) -> None:
    """Add ``episodes collect``, ``episodes build``, ``episodes stats`` and ``episodes plot`` to `app`."""
    add_command(app, "episodes collect", collect)
    add_command(app, "episodes build", build)
    add_command(app, "episodes stats", stats)
    add_command(app, "episodes plot", plot)
