"""The paper's Table I on depthkit data: seVAE vs vanilla VAE vs FFT reconstruction MSE.

Renders simulated worlds of the three densities with thin obstacles and sensor noise, adds the
real RealSense fixture, trains the seVAE and the vanilla VAE for the same budget of
sample-steps at 135x240, and evaluates both with the 64-coefficient FFT on the validation
side. A long job: run it in the background. The paper's shape is the target: seVAE's
thin-obstacle MSE well below vanilla's and FFT's, with whole-image MSE not far above vanilla's.

The paper's training set carried thin-obstacle labels on about a third of its images (21,000
of 35,000 simulated and 1,000 of 31,000 real frames); the rest trained the seVAE unweighted.
``--labeled-share S`` (default 1/3) mirrors that: after the split, thin labels are kept on
training-side simulated images with thin obstacles until they are a share S of all training
images, and withheld (thin flags cleared) on the others; the validation side keeps all its
labels, so the table is measured the same way for every model. ``--label-unit image`` (the
default, the paper's per-image share) spreads the labelled images evenly over the frames of
every world, at an offset drawn from ``--label-seed``; ``--label-unit world`` keeps them on
whole worlds instead (few distinct rods, which the seVAE can memorise).

The paper's seVAE trained on clean simulated and noisy real images; the flights encode clean
renders. ``--clean-share C`` (default 0.5) renders the simulated worlds both ways, each world
with the sim's sensor noise and without (the same views), so that clean renders are a share C
of the simulated images: every world in the more common kind, the first ones also in the
other (C = 0: noisy only, as before; C = 1: clean only). A world's two renders are one
sequence, so the split keeps them on one side.

The budget is ``--budget`` sample-steps per model (frames seen in training, default 600,000),
turned into whole epochs. Training runs in ``--curve`` segments; after each, the model's
checkpoint is evaluated on the validation side, so ``curve.csv`` / ``curve.png`` show whole-image
and thin-pixel MSE against sample-steps for both models: whether more budget would still move
the table. ``--parallel`` trains the two models at once, one process each with half the CPU
threads (on a CPU that beats one model after the other). Every step resumes: run the same
command again after an interruption.

``--fork-from DIR`` starts ``--out`` from a copy of DIR's store: the same worlds, split and
validation frames, so runs that differ in their labels or options can train at once without
re-sharing each other's labels; with ``--clean-share 0`` the fork's clean training-side
renders are removed, and training sees the noisy renders only.

Usage: python experiments/table1.py [--out experiments/out/table1] [--presets sparse,medium,dense]
       [--worlds 17] [--frames 200] [--budget 600000] [--curve 6] [--labeled-share 0.333]
       [--label-unit image|world] [--clean-share 0.5] [--weights batch|image] [--world-seed 1]
       [--lr 5e-4] [--lr-schedule cosine|constant] [--warmup 100]
       [--models sevae,vae] [--parallel] [--seed 0] [--nu-min 15] [--fork-from DIR] [--compare CKPT ...]
"""

from __future__ import annotations

import argparse
import csv
import math
import multiprocessing as mp
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from depthkit.data import load_split, make_split, split_names, split_table
from depthkit.eval import evaluate_recon
from depthkit.eval.recon import REGIONS
from depthkit.ingest.ros import ingest_many
from depthkit.ingest.sim import ingest_sim
from depthkit.label.rewrite import rewrite_labels
from depthkit.sim import THIN_LIMIT_M
from depthkit.store import Store, create_store, open_store
from depthkit.train import SeVAEConfig, train_sevae
from depthkit.train.curves import save_line_chart

FIXTURE = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "realsense"
SPLIT = "table1"
CURVE_FIELDS = ["model", "epoch", "sample_steps", "sim_entire_mse", "sim_thin_mse", "real_entire_mse", "seconds"]


def share_labels(
    store: Store, train: list[tuple[str, np.ndarray]], share: float, unit: str = "image", seed: int = 0
) -> tuple[int, int]:
    """Keep thin labels on training-side sim images with thin obstacles that make up `share` of
    all training images, spread over the frames of every world (``unit="image"``) or kept on
    whole worlds (``unit="world"``); clear them on the other training images.

    A sim object is thin by its width (`THIN_LIMIT_M`, the rule the renderer labels by), so the
    labels can be restored: running again with another share gives the same store as running
    with that share at first. Returns (labeled images, training images)."""
    if unit == "image":
        return _share_labels_per_image(store, train, share, seed)
    if unit != "world":
        raise SystemExit(f"--label-unit must be image or world, got {unit!r}")
    sim = sorted(sid for sid, _ in train if store.shard(sid).kind == "sim")
    total = sum(len(frames) for _, frames in train)
    truth, labeled = {}, {}
    for sid in sim:
        table = store.shard(sid).objects()
        truth[sid] = np.asarray(table["width_m"]) < THIN_LIMIT_M
        labeled[sid] = len(np.unique(np.asarray(table["frame"])[truth[sid]]))
    kept: set[str] = set(sim)
    for k in range(len(sim) + 1):  # k sequences spread evenly over the id order (and so the presets)
        kept = {sim[(i * len(sim)) // k] for i in range(k)} if k else set()
        if sum(labeled[sid] for sid in kept) >= share * total:
            break
    for sid in sim:
        table = store.shard(sid).objects()
        want = truth[sid] if sid in kept else np.zeros(len(truth[sid]), dtype=bool)
        if not np.array_equal(np.asarray(table["thin"], dtype=bool), want):
            table["thin"] = want
            rewrite_labels(store, sid, objects=table)
    return sum(labeled[sid] for sid in kept), total


def labeled_frames(thin_frames: dict[str, np.ndarray], count: int, seed: int) -> dict[str, np.ndarray]:
    """`count` frames taken from every shard's `thin_frames` in proportion to their number
    (largest remainders, ties in id order), evenly spaced within each shard from an offset
    that (seed, shard) fixes."""
    total = sum(len(f) for f in thin_frames.values())
    count = min(count, total)
    quota = {sid: count * len(f) / total if total else 0.0 for sid, f in thin_frames.items()}
    take = {sid: int(q) for sid, q in quota.items()}
    spare = count - sum(take.values())
    for sid in sorted(quota, key=lambda k: (-(quota[k] - take[k]), k))[:spare]:
        take[sid] += 1
    out = {}
    for sid, frames in thin_frames.items():
        n, m = take[sid], len(frames)
        offset = np.random.default_rng([seed, *sid.encode()]).random()
        out[sid] = frames[np.floor((np.arange(n) + offset) * m / max(n, 1)).astype(np.int64)] if n else frames[:0]
    return out


def _share_labels_per_image(
    store: Store, train: list[tuple[str, np.ndarray]], share: float, seed: int
) -> tuple[int, int]:
    total = sum(len(frames) for _, frames in train)
    truth, thin_frames = {}, {}
    for sid, frames in train:
        if store.shard(sid).kind != "sim":
            continue
        table = store.shard(sid).objects()
        truth[sid] = np.asarray(table["width_m"]) < THIN_LIMIT_M
        with_thin = np.unique(np.asarray(table["frame"])[truth[sid]])
        thin_frames[sid] = with_thin[np.isin(with_thin, frames)]  # training-side frames only
    chosen = labeled_frames(thin_frames, math.ceil(share * total - 1e-9), seed)
    for sid, frames in train:
        if sid not in truth:
            continue
        table = store.shard(sid).objects()
        frame = np.asarray(table["frame"])
        # labels stay on the chosen frames and on frames off the training side
        want = truth[sid] & (np.isin(frame, chosen[sid]) | ~np.isin(frame, frames))
        if not np.array_equal(np.asarray(table["thin"], dtype=bool), want):
            table["thin"] = want
            rewrite_labels(store, sid, objects=table)
    return sum(len(f) for f in chosen.values()), total


def render_counts(worlds: int, clean_share: float) -> tuple[int, int]:
    """(worlds rendered clean, worlds rendered with sensor noise) for a clean share of the renders."""
    if not 0 <= clean_share <= 1:
        raise SystemExit(f"--clean-share must lie in [0, 1], got {clean_share}")
    if clean_share >= 0.5:
        return worlds, round(worlds * (1 - clean_share) / clean_share)
    return round(worlds * clean_share / (1 - clean_share)), worlds


def prepare(
    out: Path,
    presets: list[str],
    worlds: int,
    frames: int,
    share: float,
    *,
    clean_share: float = 0.5,
    label_unit: str = "image",
    label_seed: int = 0,
    world_seed: int = 1,
) -> int:
    """Render, ingest the fixture, split once, share the labels; the number of training frames."""
    store = create_store(out / "store.zarr", exist_ok=True)
    clean, noisy = render_counts(worlds, clean_share)
    for preset in presets:  # worlds already in the store are skipped; one world's renders share its views
        for n, sensor_noise in ((noisy, True), (clean, False)):
            if n:
                ingest_sim(
                    store, preset=preset, worlds=n, frames_per_world=frames, sensor_noise=sensor_noise, seed=world_seed
                )
    print(f"sim worlds per preset: {clean} rendered clean, {noisy} with sensor noise")
    if FIXTURE.is_dir():
        ingest_many(store, sorted(FIXTURE.glob("*.bag")), say=print)
    # the split is made once: sharing labels changes the strata a new split would balance
    split = load_split(store, SPLIT) if SPLIT in split_names(store) else make_split(store, name=SPLIT, val=0.2, seed=0)
    train = split.frames(store, "train")
    labeled, total = share_labels(store, train, share, label_unit, label_seed)
    print(f"thin labels on {labeled} of {total} training images ({100 * labeled / max(total, 1):.0f} %)")
    for row in split_table(store, split):
        print(f"{row['kind']:10s} train {row['train']:5d} val {row['val']:5d} labeled train {row['train_labeled']}")
    return sum(len(frames) for _, frames in train)


@dataclass(frozen=True)
class ModelJob:
    name: str
    vanilla: bool
    store: str
    run: str
    epochs: int
    train_frames: int
    segments: int
    batch: int
    lr: float
    threads: int
    weights: str = "batch"
    lr_schedule: str = "constant"
    warmup: int = 0
    proposals: bool = False  # proposals weigh as thin labels on frames without ground truth
    seed: int = 0  # the training's own: initial weights and batch order
    nu_min: float = 15.0  # the floor of the thin-pixel weight (the paper's 15)


def _curve_rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def train_model(job: ModelJob) -> str:
    """Train one model segment by segment, evaluating after each; its checkpoint."""
    import torch

    torch.set_num_threads(job.threads)
    run = Path(job.run)
    curve_path = run / "curve.csv"
    for k in range(1, job.segments + 1):
        epochs = max(1, round(k * job.epochs / job.segments))
        done = {int(r["epoch"]) for r in _curve_rows(curve_path)}
        if epochs in done:
            continue
        t = time.perf_counter()
        cfg = SeVAEConfig(
            store=job.store,
            out=job.run,
            split=SPLIT,
            epochs=epochs,
            batch=job.batch,
            lr=job.lr,
            lr_schedule=job.lr_schedule,
            warmup=job.warmup,
            weights=job.weights,
            proposals=job.proposals,
            seed=job.seed,
            nu_min=job.nu_min,
            size="135x240",
            vanilla=job.vanilla,
            workers=1 if job.threads < 2 else 2,
            val_every=max(1, job.epochs // job.segments),
            cache=True,  # decoded and resampled once, not every epoch (train/cache.py)
            resume=(run / "last.pt").exists(),
        )
        train_sevae(cfg, say=lambda m: print(f"[{job.name}] {m}", flush=True))
        recon = evaluate_recon(job.store, split=SPLIT, side="val", checkpoints=[run / "last.pt"], fft=False)
        method = recon.methods[0]

        def mse(group: str, region: str, recon=recon, method=method) -> float:
            try:
                return recon.value(group, method, region)
            except KeyError:
                return math.nan

        row = {
            "model": job.name,
            "epoch": epochs,
            "sample_steps": epochs * job.train_frames,
            "sim_entire_mse": mse("simulated", REGIONS[0]),
            "sim_thin_mse": mse("simulated", REGIONS[1]),
            "real_entire_mse": mse("real", REGIONS[0]),
            "seconds": round(time.perf_counter() - t, 1),
        }
        new = not curve_path.is_file()
        with open(curve_path, "a", newline="") as f:
            wr = csv.DictWriter(f, fieldnames=CURVE_FIELDS)
            if new:
                wr.writeheader()
            wr.writerow(row)
        print(f"[{job.name}] {row}", flush=True)
    return str(run / "last.pt")


def save_curves(out: Path, names: list[str]) -> None:
    """curve.csv of every model in one file and curve.png: MSE against sample-steps."""
    rows = [r for n in names for r in _curve_rows(out / n / "curve.csv")]
    if not rows:
        return
    with open(out / "curve.csv", "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=CURVE_FIELDS)
        wr.writeheader()
        wr.writerows(rows)
    for metric, title in (("sim_entire_mse", "entire image"), ("sim_thin_mse", "thin-obstacle pixels")):
        series: dict[str, list[float]] = {}
        xs: list[float] = []
        for n in names:
            mine = [r for r in rows if r["model"] == n]
            series[n] = [float(r[metric]) for r in mine]
            xs = [float(r["sample_steps"]) / 1000 for r in mine] if len(mine) > len(xs) else xs
        width = max(len(v) for v in series.values())
        series = {k: v + [math.nan] * (width - len(v)) for k, v in series.items()}
        save_line_chart(
            out / f"curve_{metric}.png",
            series,
            x=xs,
            title=f"validation MSE, simulated, {title}",
            xlabel="thousand sample-steps",
            log_y=True,
        )


def fork(source: Path, out: Path, clean_share: float) -> None:
    """`out`'s store as a copy of `source`'s (once), without clean training renders when
    `clean_share` is 0; the split and the validation side are the source's."""
    path = out / "store.zarr"
    if path.exists():
        return
    if not (source / "store.zarr").is_dir():
        raise SystemExit(f"{source / 'store.zarr'}: no store to fork; run experiments/table1.py --out {source} first")
    partial = out / "store.zarr.partial"
    shutil.rmtree(partial, ignore_errors=True)
    shutil.copytree(source / "store.zarr", partial)
    if clean_share == 0:
        store = open_store(partial, "a")
        split = load_split(store, SPLIT)
        for shard in list(store.shards("sim")):
            clean = not shard.extra.get("config", {}).get("sensor_noise", True)
            if clean and split.side_of_sequence(shard.sequence) == "train":
                store.remove_shard(shard.id)
    partial.rename(path)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="experiments/out/table1")
    ap.add_argument("--presets", default="sparse,medium,dense")
    ap.add_argument("--worlds", type=int, default=17, help="worlds per preset")
    ap.add_argument("--frames", type=int, default=200, help="frames per world")
    ap.add_argument("--budget", type=int, default=600_000, help="sample-steps per model (frames seen in training)")
    ap.add_argument("--epochs", type=int, default=0, help="epochs instead of --budget")
    ap.add_argument("--curve", type=int, default=6, help="evaluation points along training")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=5e-4)
    ap.add_argument("--labeled-share", type=float, default=1 / 3, help="share of training images with thin labels")
    ap.add_argument("--label-unit", default="image", choices=["image", "world"], help="labels kept per image or world")
    ap.add_argument("--label-seed", type=int, default=0, help="where in each world the labelled images start")
    ap.add_argument("--world-seed", type=int, default=1, help="seed of the simulated worlds (tune on another)")
    ap.add_argument("--clean-share", type=float, default=0.5, help="share of sim renders without sensor noise")
    ap.add_argument("--weights", default="batch", choices=["image", "batch"], help="seVAE nu per batch or per image")
    ap.add_argument("--lr-schedule", default="cosine", choices=["constant", "cosine"])
    ap.add_argument("--warmup", type=int, default=100, help="optimiser steps of linear learning-rate warm-up")
    ap.add_argument("--models", default="sevae,vae", help="which to train: sevae, vae or both")
    ap.add_argument("--name", default="", help="suffix of the run folders (sevae<name>, vae<name>)")
    ap.add_argument("--parallel", action="store_true", help="train the models at once, one process each")
    ap.add_argument("--threads", type=int, default=0, help="torch threads per training (default: shared out)")
    ap.add_argument("--compare", nargs="*", default=[], help="more checkpoints to evaluate beside these")
    ap.add_argument("--seed", type=int, default=0, help="the trainings' initial weights and batch order")
    ap.add_argument("--nu-min", type=float, default=15.0, help="the seVAE's floor of the thin-pixel weight")
    ap.add_argument("--fork-from", default="", help="start from a copy of this table1.py folder's store")
    args = ap.parse_args()
    out = Path(args.out)
    t0 = time.perf_counter()
    if args.fork_from:
        out.mkdir(parents=True, exist_ok=True)
        fork(Path(args.fork_from), out, args.clean_share)
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    train_frames = prepare(
        out,
        presets,
        args.worlds,
        args.frames,
        args.labeled_share,
        clean_share=args.clean_share,
        label_unit=args.label_unit,
        label_seed=args.label_seed,
        world_seed=args.world_seed,
    )
    epochs = args.epochs or max(1, math.ceil(args.budget / train_frames))
    print(f"data ready in {time.perf_counter() - t0:.0f} s; {epochs} epochs of {train_frames} frames per model")
    chosen = [m.strip() for m in args.models.split(",") if m.strip()]
    parallel = args.parallel and len(chosen) > 1
    threads = args.threads or max(1, (os.cpu_count() or 2) // (len(chosen) if parallel else 1))
    jobs = [
        ModelJob(
            name=f"{name}{args.name}",
            vanilla=vanilla,
            store=str(out / "store.zarr"),
            run=str(out / f"{name}{args.name}"),
            epochs=epochs,
            train_frames=train_frames,
            segments=max(1, min(args.curve, epochs)),
            batch=args.batch,
            lr=args.lr,
            threads=threads,
            weights=args.weights,
            lr_schedule=args.lr_schedule,
            warmup=args.warmup,
            seed=args.seed,
            nu_min=args.nu_min,
        )
        for name, vanilla in (("sevae", False), ("vae", True))
        if name in chosen
    ]
    t = time.perf_counter()
    if parallel:  # plain processes, not a pool: each training starts its own loader workers
        procs = [mp.get_context("spawn").Process(target=train_model, args=(job,), name=job.name) for job in jobs]
        for proc in procs:
            proc.start()
        for proc in procs:
            proc.join()
        failed = [proc.name for proc in procs if proc.exitcode != 0]
        if failed:
            raise SystemExit(f"training failed: {', '.join(failed)} (run again to resume)")
        checkpoints = [Path(job.run) / "last.pt" for job in jobs]
    else:
        checkpoints = [Path(train_model(job)) for job in jobs]
    print(f"trained {', '.join(j.name for j in jobs)} in {time.perf_counter() - t:.0f} s")
    save_curves(out, [j.name for j in jobs])
    checkpoints += [Path(c) for c in args.compare]
    recon = evaluate_recon(
        out / "store.zarr", split=SPLIT, side="val", checkpoints=checkpoints, fft=True, out=out / "recon"
    )
    print(recon.markdown)
    print(f"budget {epochs * train_frames} sample-steps per model ({epochs} epochs of {train_frames} frames)")
    print(f"total {time.perf_counter() - t0:.0f} s; files in {out / 'recon'} and {out}/curve_*.png")


if __name__ == "__main__":
    main()
