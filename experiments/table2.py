"""The paper's Table II on depthkit data, in one command: seVAE + CPN vs end-to-end vs blind.

The recipe that flew best at a CPU budget, end to end:

1. **episodes**: `--episodes` collision episodes shared out over worlds of the three presets,
   flown by the planner fed by the geometry oracle at the course speed, a share `--explore` of
   horizon-long blocks holding random primitives, from starts heading within `--heading`
   degrees of +x, with `--alternatives K` counterfactual primitives recorded per step; built
   into datapoints with mirrors and `--pad` padding (`--workers` processes collect);
2. **models**: the CPN on the frozen seVAE's latents (`--vae`, e.g. from `table1.py`), the
   end-to-end baseline (ResNet-8 on 135x240 depth) for the same number of epochs, and the
   blind CPN (zeros for the latent: state and actions only), the floor that shows what the
   image adds; their validation metrics are printed beside a constant base-rate predictor;
3. **planner setting**: the threshold and yaw margin of each of `--tune-methods` (the two
   learnt methods) is chosen among `--settings` on `--tune-runs` courses per preset flown with
   seed `--tune-seed`, worlds and starts that the table does not use; the blind CPN flies the
   seVAE-CPN's setting;
4. **Table II**: `--runs` courses per preset per method with seed `--seed` at `--speed`
   (the paper's 20 runs at 1.0 m/s by default), each method at its own setting, with the 95 %
   Wilson interval of every success rate and what each collision hit. With `--sensor-noise`
   the table is flown a second time with the sim's sensor noise on the flight camera (the
   model of ``ingest sim --sensor-noise``: depth noise, stereo shadows, thin-obstacle
   dropouts), into `--out`/sensor-noise/table.md, at the settings chosen on clean flights.

Every stage keeps what it made under `--out` and is skipped when run again (collected worlds,
datapoints, finished training runs, flown evaluations), so an interrupted run resumes where
it stopped. A long job (hours on a 2-core CPU): run it in the background.

Usage: python experiments/table2.py --vae experiments/out/table1/sevae/last.pt [--out experiments/out/table2]
       [--episodes 540] [--epochs 5] [--runs 20] [--speed 1.0] [--settings 0.5:0,0.15:1,0.15:2,0.3:2]
       [--tune-runs 3] [--tune-methods seVAE-CPN,end-to-end] [--workers 2] [--sensor-noise]
       [--lr 5e-4] [--lr-schedule constant|cosine] [--warmup 0] [--collect-seed 0] [--name SUFFIX]
       [--train-only]

`--train-only` with `--name` and `--collect-seed` is the learning-rate sweep of the three
networks on episodes the table does not use (`experiments/cpn_sweep.sh`).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from depthkit.cluster import failed, run_tasks
from depthkit.episodes.build import build_datapoints, datapoint_names, episode_stats
from depthkit.episodes.collect import CollectConfig, collect_world, collect_worlds
from depthkit.navigation.evaluate import Method, evaluate_nav, summarize, write_table
from depthkit.navigation.policy import PolicyConfig, planner_policy_maker
from depthkit.navigation.run import NavConfig
from depthkit.sim.world import PRESETS
from depthkit.store import create_store, open_store
from depthkit.train.cpn import CPNTrainConfig, train_cpn

PAPER = "paper (20 runs each): seVAE-CPN 95/80/60 %, end-to-end 95/75/45 % (sparse/medium/dense)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vae", required=True, help="seVAE checkpoint (e.g. from experiments/table1.py)")
    ap.add_argument("--out", default="experiments/out/table2")
    ap.add_argument("--episodes", type=int, default=540)
    ap.add_argument("--presets", default="sparse,medium,dense", help="presets the episodes are collected in")
    ap.add_argument("--explore", type=float, default=0.3, help="share of random horizon-long blocks")
    ap.add_argument("--heading", type=float, default=30.0, help="start heading within ± degrees of +x")
    ap.add_argument("--alternatives", type=int, default=4, help="counterfactual primitives recorded per step")
    ap.add_argument("--pad", default="hold", choices=["hold", "random"], help="horizon padding after a crash")
    ap.add_argument("--epochs", type=int, default=5, help="epochs of every network (CPN, end-to-end, blind)")
    ap.add_argument("--runs", type=int, default=20, help="courses per preset per method in the table")
    ap.add_argument("--seed", type=int, default=1, help="worlds and starts of the table")
    ap.add_argument("--settings", default="0.5:0,0.15:1,0.15:2,0.3:2", help="threshold:margin candidates")
    ap.add_argument("--tune-runs", type=int, default=3, help="courses per preset per candidate setting")
    ap.add_argument(
        "--tune-methods",
        default="seVAE-CPN,end-to-end",
        help="methods whose setting is chosen on their own; the others fly the first one's",
    )
    ap.add_argument("--tune-seed", type=int, default=0, help="worlds and starts the setting is chosen on")
    ap.add_argument("--distance", type=float, default=150.0)
    ap.add_argument("--speed", type=float, default=1.0, help="course (and collection) speed, m/s")
    ap.add_argument("--workers", type=int, default=2, help="processes that collect and fly")
    ap.add_argument("--sensor-noise", action="store_true", help="fly the table again with a noisy flight camera")
    ap.add_argument("--lr", type=float, default=5e-4, help="Adam learning rate of every network")
    ap.add_argument("--lr-schedule", default="constant", choices=["constant", "cosine"])
    ap.add_argument("--warmup", type=int, default=0, help="optimiser steps of linear learning-rate warm-up")
    ap.add_argument("--collect-seed", type=int, default=0, help="seed of the first preset's collection worlds")
    ap.add_argument("--name", default="", help="suffix of the three run folders (cpn-hold<name>, ...)")
    ap.add_argument("--train-only", action="store_true", help="stop after training: validation metrics only")
    args = ap.parse_args()
    out = Path(args.out)
    t0 = time.perf_counter()
    episodes = collect(args, out)
    models = train_models(args, episodes, out)
    if args.train_only:
        print(f"total {time.perf_counter() - t0:.0f} s; trained only (--train-only); files in {out}")
        return
    tuned = [m.strip() for m in args.tune_methods.split(",") if m.strip()]
    settings = {m.name: choose_setting(args, m, out) for m in models if m.name in tuned}
    for m in models:  # the others fly the setting of the first method tuned
        settings.setdefault(m.name, settings[tuned[0]])
    table = fly(args, models, settings, out)
    print(table)
    if args.sensor_noise:
        print("with sensor noise on the flight camera:")
        print(fly(args, models, settings, out, sensor_noise=True))
    print(PAPER)
    print(f"total {time.perf_counter() - t0:.0f} s; files in {out}")


def collect(args: argparse.Namespace, out: Path) -> str:
    """Collect (worlds already there are skipped) and build the datapoints once; the store."""
    t0 = time.perf_counter()
    path = out / "episodes.zarr"
    store = create_store(path, exist_ok=True)
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    policy_cfg = PolicyConfig(scorer="oracle", explore=args.explore, speed=args.speed)
    for i, preset in enumerate(presets):
        share = args.episodes // len(presets) + (i < args.episodes % len(presets))
        cfg = CollectConfig(
            preset=preset,
            episodes=share,
            episodes_per_world=20,
            timeout_s=30.0,
            seed=args.collect_seed + i,
            heading_deg=args.heading,
            alternatives=args.alternatives,
            policy=policy_cfg.describe(),
        )
        tasks = collect_worlds(store, cfg, policy=planner_policy_maker(policy_cfg))
        outcomes = run_tasks(
            collect_world,
            tasks,
            workers=args.workers if args.workers > 1 else None,  # a Dask cluster only to share work out
            label=lambda t: f"{t.cfg.preset} world {t.index}",
        )
        bad = failed(outcomes)
        if bad:
            raise SystemExit("collection failed: " + "; ".join(f"{o.label}: {o.error}" for o in bad))
    store = open_store(path, "a")  # the worlds were committed by the tasks' own handles
    if args.pad not in datapoint_names(store):
        build_datapoints(store, name=args.pad, flip=True, pad=args.pad)
    print(f"episodes: {json.dumps(episode_stats(store))}")
    print(f"collected and built in {time.perf_counter() - t0:.0f} s")
    return str(path)


def train_models(args: argparse.Namespace, store: str, out: Path) -> list[Method]:
    """The three networks, each for `--epochs` (a finished run is left as it is)."""
    common: dict[str, Any] = {
        "store": store,
        "datapoints": args.pad,
        "batch": 64,
        "lr": args.lr,
        "lr_schedule": args.lr_schedule,
        "warmup": args.warmup,
        "epochs": args.epochs,
    }
    runs = {
        "seVAE-CPN": (out / f"cpn-{args.pad}{args.name}", {"vae": args.vae}),
        "end-to-end": (out / f"e2e-{args.pad}{args.name}", {"vae": None, "end_to_end": True, "size": "135x240"}),
        "blind CPN": (out / f"blind-{args.pad}{args.name}", {"vae": None, "blind": True}),
    }
    for name, (run, options) in runs.items():
        t = time.perf_counter()
        if not (run / "last.pt").exists():  # stopped before its first epoch ended: nothing to keep
            (run / "config.json").unlink(missing_ok=True)
        cfg = CPNTrainConfig(out=str(run), resume=(run / "last.pt").exists(), **common, **options)
        train_cpn(cfg, say=print)
        print(f"{name}: trained in {time.perf_counter() - t:.0f} s")
        report_cpn(name, run)
    return [
        Method("seVAE-CPN", str(runs["seVAE-CPN"][0] / "best.pt"), args.vae),
        Method("end-to-end", str(runs["end-to-end"][0] / "best.pt")),
        Method("blind CPN", str(runs["blind CPN"][0] / "best.pt")),
    ]


def report_cpn(name: str, run: Path) -> None:
    """Validation BCE of the best epoch (the one flown) beside the base rate; ROC-AUC per step."""
    metrics = [line.split(",") for line in (run / "metrics.csv").read_text().splitlines()]
    rows = [dict(zip(metrics[0], m, strict=True)) for m in metrics[1:]]
    best = min(rows, key=lambda r: float(r["val_bce"]))  # the epoch kept as best.pt
    print(
        f"{name}: validation BCE {float(best['val_bce']):.4f} (best epoch {best['epoch']} of {len(rows)}, kept as "
        f"best.pt) vs constant base-rate predictor {float(best['base_rate_bce']):.4f}; min ROC-AUC over steps "
        f"{float(best['val_auc_min']):.3f}"
    )


def parse_settings(text: str) -> list[tuple[float, int]]:
    out = []
    for item in text.split(","):
        threshold, _, margin = item.strip().partition(":")
        out.append((float(threshold), int(margin or 0)))
    return out


def flown(
    args: argparse.Namespace,
    method: Method,
    setting: tuple[float, int],
    runs: int,
    seed: int,
    folder: Path,
    sensor_noise: bool = False,
) -> list[dict[str, Any]]:
    """The runs of `method` on `runs` courses per preset (`seed`) at `setting` (threshold,
    margin), flown into `folder` unless a finished evaluation of as many runs is there."""
    if (folder / "table.csv").is_file():  # written once the evaluation has ended
        rows = [json.loads(line) for line in (folder / "runs.jsonl").read_text().splitlines() if line]
        if len(rows) == runs * len(PRESETS):
            return rows
    threshold, margin = setting
    config = NavConfig(distance_m=args.distance, speed=args.speed, threshold=threshold, neighbours=margin)
    evaluate_nav(
        [method],
        list(PRESETS),
        runs=runs,
        seed=seed,
        config=config,
        out=folder,
        workers=args.workers,
        sensor_noise=sensor_noise,
    )
    return [json.loads(line) for line in (folder / "runs.jsonl").read_text().splitlines() if line]


def choose_setting(args: argparse.Namespace, method: Method, out: Path) -> tuple[float, int]:
    """The candidate with most successes on the tuning courses (the first listed on a tie)."""
    scores = []
    for threshold, margin in parse_settings(args.settings):
        folder = out / "tune" / (method.name.replace(" ", "_") + args.name) / f"t{threshold}-m{margin}"
        rows = flown(args, method, (threshold, margin), args.tune_runs, args.tune_seed, folder)
        wins = sum(bool(r["success"]) for r in rows)
        scores.append(((threshold, margin), wins, len(rows)))
        print(f"{method.name}: threshold {threshold}, margin ±{margin}: {wins}/{len(rows)} on seed {args.tune_seed}")
    best = max(scores, key=lambda s: s[1])
    print(f"{method.name}: flies threshold {best[0][0]}, margin ±{best[0][1]}")
    return best[0]


def fly(
    args: argparse.Namespace,
    methods: list[Method],
    settings: dict[str, tuple[float, int]],
    out: Path,
    sensor_noise: bool = False,
) -> str:
    """Every method on the table's courses at its own setting; one table of them all (in
    `out`, or `out`/sensor-noise when the flight camera is noisy)."""
    rows: list[dict[str, Any]] = []
    nav = "nav-sensor-noise" if sensor_noise else "nav"
    for method in methods:
        folder = out / nav / (method.name.replace(" ", "_") + args.name)
        rows += flown(args, method, settings[method.name], args.runs, args.seed, folder, sensor_noise)
    names = [m.name for m in methods]
    if sensor_noise:
        out = out / "sensor-noise"
        out.mkdir(parents=True, exist_ok=True)
    write_table(out, summarize(rows, names, list(PRESETS)), names, list(PRESETS))
    chosen = ", ".join(f"{n} {t}/±{m}" for n, (t, m) in settings.items())
    camera = "noisy flight camera (sim sensor noise)" if sensor_noise else "clean flight camera"
    note = (
        f"\n{args.runs} runs per preset per method, {args.distance:.0f} m at {args.speed} m/s, seed {args.seed}, "
        f"{camera}; planner threshold/margin chosen on seed {args.tune_seed}: {chosen}\n"
    )
    with open(out / "table.md", "a") as f:
        f.write(note)
    return (out / "table.md").read_text()


if __name__ == "__main__":
    main()
