"""`depthkit eval nav`: success rates of methods over presets, as the paper's Table II.

Each run gets a fresh world (three 50 m sections) and a random start (position across the
course, heading); every method flies the same worlds from the same starts. Runs go to
worker processes (each with its own offscreen renderer). Results: ``table.md`` and
``table.csv`` (success % per preset and method, collisions per section, mean speed, path
length, decisions/s), ``runs.jsonl`` and a top-down PNG per run.
"""

from __future__ import annotations

import csv
import json
import multiprocessing as mp
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from depthkit.navigation.run import SECTION_NAMES, NavConfig, fly_course
from depthkit.progress import make_progress
from depthkit.sim.noise import apply_sensor_noise
from depthkit.vehicle.camera import camera_intrinsics
from depthkit.vehicle.dynamics import RobotState

__all__ = [
    "Method",
    "NavJob",
    "encoder_precision_of",
    "evaluate_nav",
    "learned_scorer_factory",
    "sensor_camera",
    "start_state",
    "wilson_interval",
]

Z95 = 1.959964  # two-sided 95 % normal quantile


def wilson_interval(successes: int, runs: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a success rate, in %: unlike the normal approximation it
    stays inside [0, 100] and says something at 20/20 (83.9-100 %), where 20 runs leave a
    wide band that a difference between two methods has to clear."""
    if runs <= 0:
        return (0.0, 100.0)
    p = successes / runs
    denom = 1 + z * z / runs
    centre = (p + z * z / (2 * runs)) / denom
    half = z * float(np.sqrt(p * (1 - p) / runs + z * z / (4 * runs * runs))) / denom
    return (100.0 * max(0.0, centre - half), 100.0 * min(1.0, centre + half))


@dataclass(frozen=True)
class Method:
    """A planner's scorer: seVAE + CPN (`vae` set), the end-to-end CPN (`vae` None), or a
    geometry oracle (``cpn="oracle"``, for checking the harness)."""

    name: str
    cpn: str
    vae: str | None = None
    precision: str = "auto"  # auto | fp32 | bf16 autocast for the encoder and the CPN


@dataclass(frozen=True)
class NavJob:
    preset: str
    run: int
    seed: int
    method: Method
    config: NavConfig
    width: int
    height: int
    max_depth_m: float
    sensor_noise: bool
    rrd: str | None = None  # this run's part of the --rrd view (depthkit.view.flight)


def start_state(world: Any, cfg: NavConfig, rng: np.random.Generator) -> RobotState:
    """A collision-free start at the beginning of the course, random across it, random heading."""
    for _ in range(200):
        p = np.array([1.5, rng.uniform(*cfg.start_y_m), cfg.height_m])
        if world.signed_distance(p[None])[0] > cfg.robot.radius + 0.5:
            return RobotState(position=p, yaw=float(np.radians(rng.uniform(-1, 1) * cfg.start_heading_deg)))
    return RobotState(position=np.array([1.5, 0.0, cfg.height_m]))


def learned_scorer_factory(
    method: Method, max_depth_m: float, sensor_noise: bool, fx: float
) -> Callable[[Callable[[], tuple[np.ndarray, float]], np.ndarray], Any]:
    """Loads the models once; returns make_scorer(pose_fn, depth) for `fly_course`."""
    import torch

    from depthkit.models.input import depth_to_input
    from depthkit.models.load import load_cpn, load_model
    from depthkit.models.precision import autocast, channels_last, resolve_precision, to_layout
    from depthkit.planning.planner import cpn_scorer

    if method.cpn == "oracle":
        raise ValueError("the geometry oracle needs the world: use oracle_factory")
    precision = resolve_precision(method.precision)
    cpn, state = load_cpn(method.cpn)
    if state.get("blind"):  # state and actions only: the image is never looked at
        no_image = torch.zeros(int(state["model_config"]["latent"]))
        return lambda pose, depth_m: cpn_scorer(cpn, no_image, precision)
    channels_last(cpn)
    encoder = None
    # the encoder runs at the precision the CPN's training latents were made with (fp32 for
    # checkpoints that do not say), whatever the CPN runs at: a flight sees latents as in training
    encoder_precision = resolve_precision(encoder_precision_of(state))
    if method.vae is not None:
        encoder, _ = load_model(method.vae)
        channels_last(encoder)
        size = encoder.size
    else:
        size = tuple(state["input_size"])
    rng = np.random.default_rng(0)

    def make(pose: Callable[[], tuple[np.ndarray, float]], depth_m: np.ndarray) -> Any:
        valid = depth_m > 0
        if sensor_noise:
            depth_m, valid = apply_sensor_noise(depth_m, np.zeros(depth_m.shape, np.uint16), fx, [], rng, max_depth_m)
        x = depth_to_input(
            depth_m, valid & (depth_m <= max_depth_m), depth_unit_m=1.0, max_depth_m=max_depth_m, size=size
        )
        with torch.no_grad():
            x = to_layout(x)
            if encoder is not None:
                with autocast(encoder_precision):
                    latent = encoder.encode(x)[0]
            else:
                with autocast(precision):
                    latent = cpn.image_features(x)[0]  # type: ignore[operator]
        return cpn_scorer(cpn, latent.float(), precision)

    return make


def encoder_precision_of(cpn_state: dict[str, Any]) -> str:
    """The precision a CPN checkpoint's training latents were encoded with: ``fp32`` or ``bf16``
    (``fp32``, what episode latents have always been made with, where it does not say)."""
    found = cpn_state.get("latent_precision")
    return found if found in ("fp32", "bf16") else "fp32"


def sensor_camera(
    render: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    world: Any,
    fx: float,
    max_depth_m: float,
    rng: np.random.Generator,
) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """`render` as a stereo camera would report it: the sim's sensor noise model
    (`depthkit.sim.noise`, as ``ingest sim --sensor-noise`` applies it, thin-obstacle dropouts
    included), invalid pixels 0. Every method flies through the same noisy camera."""
    thin_ids = [o.instance for o in world.objects if o.thin]

    def noisy(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        depth, ids = render(pose)
        depth, valid = apply_sensor_noise(depth, ids, fx, thin_ids, rng, max_depth_m)
        return np.where(valid, depth, 0.0).astype(np.float32), ids

    return noisy


def _run_job(job: NavJob) -> dict[str, Any]:
    from depthkit.navigation.scorers import geometry_scorer
    from depthkit.sim.render import Renderer
    from depthkit.sim.world import generate_world, preset_config

    world = generate_world(
        preset_config(job.preset, seed=job.seed * 1000 + job.run), name=f"{job.preset}-{job.seed}-{job.run}"
    )
    rng = np.random.default_rng([job.seed, job.run])
    start = start_state(world, job.config, rng)
    intr = camera_intrinsics(job.width, job.height)
    renderer = Renderer(job.width, job.height, intr, job.max_depth_m)
    make: Callable[[Callable[[], tuple[np.ndarray, float]], np.ndarray], Any]
    try:
        if job.method.cpn == "oracle":

            def oracle(pose: Callable[[], tuple[np.ndarray, float]], depth: np.ndarray) -> Any:
                return geometry_scorer(world, pose, job.config.robot.radius, job.config.timing.action_dt)

            make = oracle
        else:
            make = learned_scorer_factory(job.method, job.max_depth_m, False, intr.fx)  # noise: in the camera
        recorder = None
        if job.rrd is not None:
            from depthkit.view.flight import FlightRecorder, flight_entity

            entity = flight_entity(job.method.name, job.preset, job.run)
            action_dt = job.config.timing.action_dt
            recorder = FlightRecorder(job.rrd, entity, world, intr, job.width, job.height, action_dt=action_dt)
        camera: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]] = lambda p: renderer.render(world, p)  # noqa: E731
        if job.sensor_noise:
            camera = sensor_camera(
                camera, world, intr.fx, job.max_depth_m, np.random.default_rng([job.seed, job.run, 1])
            )
        result = fly_course(world, make, camera, job.config, start, on_decision=recorder)
        if recorder is not None:
            recorder.finish(result.trajectory, result.collision_point, result.outcome)
    finally:
        renderer.close()
    return {
        "preset": job.preset,
        "run": job.run,
        "method": job.method.name,
        **result.summary(),
        "trajectory": result.trajectory.tolist(),
        "world_seed": job.seed * 1000 + job.run,
    }


def _picture(out: Path, row: dict[str, Any], config: NavConfig) -> None:
    from depthkit.episodes.plot import save_flight_picture
    from depthkit.sim.world import generate_world, preset_config

    world = generate_world(preset_config(row["preset"], seed=row["world_seed"]))
    title = f"{row['method']}, {row['preset']} course, run {row['run']}: {row['outcome']}"
    save_flight_picture(
        out,
        world,
        np.asarray(row["trajectory"]),
        row["collision_point"],
        title=title,
        height_m=config.height_m,
        section_length_m=config.section_length_m,
    )


def evaluate_nav(
    methods: list[Method],
    presets: list[str],
    *,
    runs: int = 20,
    config: NavConfig | None = None,
    seed: int = 0,
    out: str | Path = "nav-eval",
    width: int = 480,
    height: int = 270,
    max_depth_m: float = 10.0,
    sensor_noise: bool = False,
    workers: int = 1,
    rrd: str | Path | None = None,
) -> list[dict[str, Any]]:
    """Fly every method `runs` times per preset; writes the table and pictures to `out`,
    and with `rrd` every run into that Rerun file (`depthkit.view.flight`)."""
    cfg = config or NavConfig()
    out = Path(out)
    parts = None
    if rrd is not None:
        from depthkit.view.flight import merge_recordings, part_path, parts_folder

        parts = parts_folder(rrd)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    jobs = [
        NavJob(p, r, seed, m, cfg, width, height, max_depth_m, sensor_noise)
        for p in presets
        for m in methods
        for r in range(runs)
    ]
    if parts is not None:
        jobs = [replace(j, rrd=part_path(parts, j.method.name, j.preset, j.run)) for j in jobs]
    rows: list[dict[str, Any]] = []
    # each run is kept as soon as it ends (a line of runs.jsonl and its picture), so a long
    # evaluation shows its results while it goes and an interrupted one keeps what it flew
    with make_progress() as progress, open(out / "runs.jsonl", "w") as log:
        task = progress.add_task("nav runs", total=len(jobs), rate="")

        def keep(row: dict[str, Any]) -> None:
            rows.append(row)
            log.write(json.dumps({k: v for k, v in row.items() if k != "trajectory"}) + "\n")
            log.flush()
            _picture(out / "runs" / f"{row['method']}-{row['preset']}-{row['run']:03d}.png", row, cfg)
            done = sum(r["success"] for r in rows)
            progress.update(task, advance=1, rate=f"{done}/{len(rows)} succeeded")

        if workers > 1:
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
                for row in pool.map(_run_job, jobs):
                    keep(row)
        else:
            for job in jobs:
                keep(_run_job(job))
    if rrd is not None:
        merge_recordings([j.rrd for j in jobs if j.rrd is not None], rrd)
    table = summarize(rows, [m.name for m in methods], presets)
    write_table(out, table, [m.name for m in methods], presets)
    return table


def summarize(rows: list[dict[str, Any]], methods: list[str], presets: list[str]) -> list[dict[str, Any]]:
    table = []
    for p in presets:
        for m in methods:
            sel = [r for r in rows if r["preset"] == p and r["method"] == m]
            if not sel:
                continue
            successes = sum(bool(r["success"]) for r in sel)
            low, high = wilson_interval(successes, len(sel))
            entry: dict[str, Any] = {
                "preset": p,
                "method": m,
                "runs": len(sel),
                "success_pct": 100.0 * successes / len(sel),
                "success_ci95_low": low,
                "success_ci95_high": high,
            }
            for s in SECTION_NAMES:
                entry[f"collisions_{s}"] = sum(r["collision_section"] == s for r in sel)
            entry["timeouts"] = sum(r["outcome"] == "timeout" for r in sel)
            entry["mean_speed"] = float(np.mean([r["mean_speed"] for r in sel]))
            entry["path_length_m"] = float(np.mean([r["path_length_m"] for r in sel]))
            entry["decisions_per_s"] = float(np.mean([r["decisions_per_s"] for r in sel]))
            table.append(entry)
    return table


def write_table(out: Path, table: list[dict[str, Any]], methods: list[str], presets: list[str]) -> None:
    if table:
        with open(out / "table.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(table[0]))
            w.writeheader()
            w.writerows(table)
    lines = ["| method | " + " | ".join(presets) + " |", "|---|" + "---|" * len(presets)]
    for m in methods:
        cells = []
        for p in presets:
            e = next((t for t in table if t["method"] == m and t["preset"] == p), None)
            cells.append(
                f"{e['success_pct']:.0f} % ({e['success_ci95_low']:.0f}-{e['success_ci95_high']:.0f})" if e else "-"
            )
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Success rate over the runs, with its 95 % Wilson interval in brackets.",
        "",
        "| preset | method | runs | success % | coll. large | coll. mixed | coll. thin | timeouts | "
        "mean speed m/s | path m | decisions/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in table:
        lines.append(
            f"| {e['preset']} | {e['method']} | {e['runs']} | {e['success_pct']:.0f} | "
            f"{e['collisions_large']} | {e['collisions_mixed']} | {e['collisions_thin']} | {e['timeouts']} | "
            f"{e['mean_speed']:.2f} | {e['path_length_m']:.1f} | {e['decisions_per_s']:.1f} |"
        )
    (out / "table.md").write_text("\n".join(lines) + "\n")
