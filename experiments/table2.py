"""The paper's Table II on depthkit data: closed-loop success, seVAE + CPN vs end-to-end.

Collects collision episodes in worlds of the `--presets` (shared out evenly), trains the CPN
on the frozen seVAE's latents and the end-to-end baseline (ResNet-8 on depth) on the same
datapoints, prints the CPN's validation metrics per horizon step beside a constant
(base-rate) predictor and beside a blind CPN (the same network given zeros for the latent,
so it learns from state and actions alone: what the image adds is the gap to it), then flies
`--runs` courses per preset per method. A long job at a CPU budget: run it in the background.

With `--planner oracle` the episodes are flown by the planner itself (fed by the geometry
oracle; a `--explore` share of horizon-long blocks hold random primitives instead) from
starts heading within `--heading` degrees of +x, so they visit the states the planner
meets in flight; `--alternatives K` records K counterfactual primitives per step.

Usage: python experiments/table2.py --vae experiments/out/table1/sevae/last.pt [--episodes 300] [--runs 5]
       [--presets dense] [--pad hold|random] [--fly-only] [--fly-blind]
       [--planner oracle --explore 0.3 --heading 30] [--alternatives 4] [--threshold 0.15 --neighbours 2]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from depthkit.episodes.build import build_datapoints, episode_stats
from depthkit.episodes.collect import CollectConfig, collect_episodes
from depthkit.navigation.evaluate import Method, evaluate_nav
from depthkit.navigation.run import NavConfig
from depthkit.store import create_store
from depthkit.train.cpn import CPNTrainConfig, train_cpn


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--vae", required=True, help="seVAE checkpoint (e.g. from experiments/table1.py)")
    ap.add_argument("--out", default="experiments/out/table2")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--cpn-epochs", type=int, default=40)
    ap.add_argument("--e2e-epochs", type=int, default=8)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--distance", type=float, default=150.0)
    ap.add_argument("--speed", type=float, default=1.5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--fly-only", action="store_true", help="reuse the models already trained in --out")
    ap.add_argument("--nav-out", default="nav", help="folder under --out for the flights")
    ap.add_argument("--presets", default="dense", help="comma-separated presets the episodes are collected in")
    ap.add_argument("--fly-blind", action="store_true", help="fly the blind CPN too")
    ap.add_argument("--pad", default="hold", choices=["hold", "random"], help="horizon padding after a crash")
    ap.add_argument("--planner", default=None, help="collect with the planner fed by 'oracle' or a CPN checkpoint")
    ap.add_argument("--explore", type=float, default=0.3, help="with --planner: share of random blocks")
    ap.add_argument("--heading", type=float, default=180.0, help="start heading within ± degrees of +x")
    ap.add_argument("--alternatives", type=int, default=0, help="counterfactual primitives recorded per step")
    ap.add_argument("--skip-blind", action="store_true", help="do not train the blind CPN")
    ap.add_argument("--threshold", type=float, default=0.5, help="planner: safe when the score is at most this")
    ap.add_argument("--neighbours", type=int, default=0, help="planner: yaw neighbours that must be safe too")
    args = ap.parse_args()
    out = Path(args.out)
    t0 = time.perf_counter()
    if not args.fly_only:
        collect_and_train(args, out)
    fly(args, out, t0)


def collect_and_train(args: argparse.Namespace, out: Path) -> None:
    t0 = time.perf_counter()
    store = create_store(out / "episodes.zarr", exist_ok=True)
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    for i, preset in enumerate(presets):
        share = args.episodes // len(presets) + (i < args.episodes % len(presets))
        cfg = CollectConfig(
            preset=preset,
            episodes=share,
            episodes_per_world=20,
            timeout_s=30.0,
            seed=i,
            heading_deg=args.heading,
            alternatives=args.alternatives,
        )
        policy = None
        if args.planner:
            from dataclasses import replace

            from depthkit.navigation.policy import PolicyConfig, make_planner_policy

            vae = None if args.planner == "oracle" else args.vae
            pcfg = PolicyConfig(scorer=args.planner, vae=vae, explore=args.explore, speed=args.speed)
            cfg = replace(cfg, policy=pcfg.describe())
            policy = make_planner_policy(pcfg, cfg, store)
        collect_episodes(store, cfg, policy=policy)
    dp = build_datapoints(store, name=args.pad, flip=True, pad=args.pad)
    stats = episode_stats(store)
    print(f"episodes: {json.dumps(stats)}")
    print(
        f"collected and built in {time.perf_counter() - t0:.0f} s; {len(dp)} datapoints, "
        f"positive ratio {dp.positive_ratio:.3f}"
    )
    common: dict[str, Any] = {"store": str(out / "episodes.zarr"), "datapoints": args.pad, "batch": 64, "lr": 5e-4}

    def train(name: str, run: Path, **options: Any) -> None:
        t = time.perf_counter()
        train_cpn(CPNTrainConfig(out=str(run), resume=(run / "last.pt").exists(), **common, **options), say=print)
        print(f"{name} trained in {time.perf_counter() - t:.0f} s")

    cpn_dir, blind_dir = out / f"cpn-{args.pad}", out / f"blind-{args.pad}"
    train("CPN", cpn_dir, vae=args.vae, epochs=args.cpn_epochs)
    if not args.skip_blind:
        train("blind CPN", blind_dir, vae=None, epochs=args.cpn_epochs, blind=True)
    for name, run in (("CPN", cpn_dir), ("blind CPN (state and actions only)", blind_dir)):
        if (run / "metrics.csv").exists():
            report_cpn(name, run)
    train("end-to-end", out / f"e2e-{args.pad}", vae=None, epochs=args.e2e_epochs, end_to_end=True, size="135x240")


def report_cpn(name: str, run: Path) -> None:
    """Validation BCE of the best epoch (the one flown) beside the base rate; ROC-AUC per step."""
    metrics = [line.split(",") for line in (run / "metrics.csv").read_text().splitlines()]
    rows = [dict(zip(metrics[0], m, strict=True)) for m in metrics[1:]]
    best = min(rows, key=lambda r: float(r["val_bce"]))  # the epoch kept as best.pt
    print(
        f"{name}: validation BCE {float(best['val_bce']):.4f} (best epoch {best['epoch']}, kept as best.pt; "
        f"last epoch {float(rows[-1]['val_bce']):.4f}) vs constant base-rate predictor "
        f"{float(best['base_rate_bce']):.4f}; min ROC-AUC over steps at the best epoch "
        f"{float(best['val_auc_min']):.3f}"
    )
    per = json.loads((run / "val_steps.json").read_text())
    print(f"{name}: per horizon step ROC-AUC, last epoch: " + " ".join(f"{a:.3f}" for a in per["auc"]))


def fly(args: argparse.Namespace, out: Path, t0: float) -> None:
    t = time.perf_counter()
    cpn_dir, e2e_dir = out / f"cpn-{args.pad}", out / f"e2e-{args.pad}"
    methods = [Method("seVAE-CPN", str(cpn_dir / "best.pt"), args.vae), Method("end-to-end", str(e2e_dir / "best.pt"))]
    if args.fly_blind:
        methods.append(Method("blind CPN", str(out / f"blind-{args.pad}" / "best.pt")))
    evaluate_nav(
        methods,
        ["sparse", "medium", "dense"],
        runs=args.runs,
        config=NavConfig(
            distance_m=args.distance, speed=args.speed, threshold=args.threshold, neighbours=args.neighbours
        ),
        out=out / args.nav_out,
        workers=args.workers,
    )
    print(f"flown in {time.perf_counter() - t:.0f} s")
    print((out / args.nav_out / "table.md").read_text())
    print("paper (20 runs each): seVAE-CPN 95/80/60 %, end-to-end 95/75/45 % (sparse/medium/dense)")
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
