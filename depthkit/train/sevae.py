"""Training the seVAE (or the vanilla VAE) from stored shards.

One readable loop: build the loaders, the model and Adam, then per epoch train, evaluate on
the split's val side, write metrics, pictures and a checkpoint. Rank 0 writes; under
``torchrun`` (``WORLD_SIZE`` > 1) the model is wrapped in DDP (gloo on CPU, NCCL on GPU),
each rank reads its own shard blocks and ``batch`` is the global batch, ``batch / ranks``
frames per rank (`depthkit.train.distributed`).

Run directory::

    config.json          the resolved config (schemas/sevae-config.schema.json)
    metrics.csv          one row per epoch
    loss.png             train / val loss per epoch
    recon_epochNNN.png   input / reconstruction / weights (thin obstacles outlined)
    last.pt              model + optimizer + metrics after the last completed epoch

Images are not mirrored unless ``flip=True`` (the paper trains on them as recorded).
``weights="batch"`` (the default) pools the thin pixels' count over each (per-process) batch
as the authors' code does (`depthkit.label.weights.pool_batch_weights`): in practice every
thin pixel weighs ν_min. ``"image"`` weighs them as the loader computed them, per image and
instance (the paper's text), which gives small far rods up to 10x a near rod's weight; on
the Table I set it cost whole-image error and near-rod error for no thin-pixel gain
(experiments/README.md, "The rest of the ablation, and a second training seed"). The rate follows ``lr_schedule`` after
``warmup`` steps, step by step (`depthkit.train.schedule`); metrics keep each epoch's last.
``precision`` ``bf16`` runs the forward pass under bf16 autocast (``auto``: where the
hardware multiplies bf16 natively); the loss, the parameters, Adam's state and the
checkpoints stay fp32, and the model runs channels-last in either precision
(`depthkit.models.precision`).

Reproducibility: the torch RNG (the reparameterisation noise, and the flip augmentation in
the loader's workers, which are seeded from it) is reset from (seed, epoch, rank) at the
start of every epoch, the training loader is made anew each epoch (its workers start from
that state) and the sampler's order depends on (seed, epoch) only. ``resume`` therefore
continues bit-for-bit with any number of workers, on one device or on as many ranks as
before. With several ranks each batch holds frames of every rank's own blocks, and each rank
draws its own noise: the losses follow a one-process run of the same global batch closely,
not bit-for-bit.
"""

from __future__ import annotations

import csv
import functools
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from depthkit import figures
from depthkit.data.dataset import StoreDataset
from depthkit.data.errors import DataError
from depthkit.data.loader import make_loader
from depthkit.errors import InputError
from depthkit.label.weights import WeightConfig, pool_batch_weights
from depthkit.models.checkpoint import load_checkpoint, load_weights, save_checkpoint
from depthkit.models.input import batch_to_input
from depthkit.models.precision import autocast, channels_last, resolve_precision, to_layout
from depthkit.models.sevae import SeVAE, SeVAEModelConfig, parse_size, sevae_loss
from depthkit.progress import make_progress
from depthkit.store import open_store
from depthkit.store.schema import validate
from depthkit.train.cache import Batches, InputCache
from depthkit.train.curves import save_line_chart
from depthkit.train.distributed import MAX_LR, Ranks, process_group
from depthkit.train.errors import TrainingError
from depthkit.train.schedule import lr_at, set_lr
from depthkit.viz import colorize_depth, colorize_heat, grid, label_tile, outline

__all__ = ["SeVAEConfig", "TrainResult", "montage", "resume_config", "train_sevae"]

CONFIG_SCHEMA = "sevae-config.schema.json"
LAST = "last.pt"
METRIC_FIELDS = [
    "epoch",
    "train_loss",
    "train_recon",
    "train_kl",
    "val_loss",
    "val_recon",
    "val_kl",
    "frames_per_s",
    "seconds",
    "lr",
]
# What a config.json written before a field's default changed holds without it: those runs
# trained with the old default, and resume with it.
WRITTEN_BEFORE: dict[str, Any] = {"weights": "image"}
# Fields a resumed run may change; every other field must match the run's config.json.
RESUMABLE = frozenset({"epochs", "workers", "lr", "resume", "precision", "val_every", "cache"})


@dataclass(frozen=True)
class SeVAEConfig:
    """Everything a run depends on; ``size=None`` means the store's frame size."""

    store: str
    out: str
    split: str | None = "default"
    epochs: int = 40
    batch: int = 64
    lr: float = 1e-4
    beta: float = 1.0
    vanilla: bool = False
    size: str | None = None
    seed: int = 0
    workers: int = 2
    resume: bool = False
    flip: bool = False  # mirror training images at random (an augmentation the paper does not use)
    precision: str = "auto"  # auto | fp32 | bf16 (autocast; loss, optimiser and checkpoints fp32)
    val_every: int = 1  # validate after every N-th epoch and the last (validation costs a share of an epoch)
    cache: bool = False  # hold the training frames in memory at the input size (train/cache.py)
    weights: str = "batch"  # batch: pooled over the batch (the authors' code) | image: per image (the paper's text)
    lr_schedule: str = "constant"  # constant | cosine (to 0 at the last epoch), after `warmup` steps
    warmup: int = 0  # optimiser steps of linear warm-up
    proposals: bool = False  # proposals weigh as thin labels on frames without ground truth
    # the weighting nu = max(w_const / p_k, nu_min) for thin instances of p_k > p_min store pixels
    w_const: float = 6000.0
    nu_min: float = 15.0
    p_min: int = 40
    # how an object-store `store` is reached (endpoint, credentials): given again on --resume,
    # never written to config.json or checkpoints
    storage_options: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        del out["storage_options"]
        return out

    def weight_config(self) -> WeightConfig:
        """The thin-pixel weighting (the paper's values by default); checked on construction."""
        return WeightConfig(self.w_const, self.nu_min, self.p_min)

    def model_config(self) -> SeVAEModelConfig:
        """What builds this run's model (the size resolved)."""
        if self.size is None:
            raise InputError("the run's size is not resolved yet")
        return SeVAEModelConfig(size=self.size, vanilla=self.vanilla, grids="paper")

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> SeVAEConfig:
        names = {f.name for f in fields(cls)}
        return cls(**(WRITTEN_BEFORE | {k: v for k, v in obj.items() if k in names}))


@dataclass(frozen=True)
class TrainResult:
    run: Path
    checkpoint: Path
    epochs: int
    metrics: list[dict[str, float]]


# -- config ---------------------------------------------------------------------------------


def _resolve(config: SeVAEConfig) -> SeVAEConfig:
    """Fill in the size from the store and check the values; validated against the schema."""
    store = open_store(config.store, storage_options=config.storage_options)
    size = config.size or f"{store.meta.height}x{store.meta.width}"
    h, w = parse_size(size)
    if h > store.meta.height or w > store.meta.width:
        raise InputError(f"--size {h}x{w} is larger than the store's frames ({store.meta.height}x{store.meta.width})")
    resolved = replace(config, size=f"{h}x{w}", store=str(config.store), out=str(config.out))
    resolved.weight_config()  # one line naming the parameters, rather than the schema's words
    validate(resolved.to_json(), CONFIG_SCHEMA, None, f"{config.out}/config.json")
    return resolved


def resume_config(out: str | Path, **changes: Any) -> SeVAEConfig:
    """The config of the run in `out` with `changes` applied and ``resume=True``: what
    ``--resume`` without repeating every option means. `train_sevae` still refuses changes to
    fields other than epochs, workers and lr."""
    saved_path = Path(out) / "config.json"
    if not saved_path.is_file():
        raise InputError(f"{out}: nothing to resume (no config.json)")
    saved = SeVAEConfig.from_json(json.loads(saved_path.read_text()))
    unknown = set(changes) - {f.name for f in fields(SeVAEConfig)}
    if unknown:
        raise InputError(f"unknown config fields {sorted(unknown)}")
    return replace(saved, **changes, out=str(out), resume=True)


def _resume_config(config: SeVAEConfig, run: Path) -> SeVAEConfig:
    saved_path = run / "config.json"
    if not saved_path.is_file():
        raise InputError(f"{run}: nothing to resume (no config.json)")
    saved = SeVAEConfig.from_json(json.loads(saved_path.read_text()))
    for f in fields(SeVAEConfig):
        if f.name in RESUMABLE or f.name in ("store", "out", "storage_options"):
            continue
        if f.name == "size" and config.size is None:
            continue
        if getattr(saved, f.name) != getattr(config, f.name):
            raise InputError(
                f"{run}: --resume with {f.name}={getattr(config, f.name)!r} but the run was started "
                f"with {getattr(saved, f.name)!r}"
            )
    return replace(
        saved,
        epochs=config.epochs,
        workers=config.workers,
        lr=config.lr,
        precision=config.precision,
        val_every=config.val_every,
        cache=config.cache,
        resume=True,
        store=config.store,
        out=config.out,
        storage_options=config.storage_options,
    )


# -- pictures and metrics ---------------------------------------------------------------------


def montage(depth: np.ndarray, valid: np.ndarray, weight: np.ndarray, recon: np.ndarray) -> np.ndarray:
    """Rows of input / reconstruction / weights for (N,H,W) arrays; thin pixels (nu > 1) outlined
    in the input and the weights."""
    tiles = []
    for d, v, wt, r in zip(depth, valid, weight, recon, strict=True):
        thin = wt > 1.0
        tin = colorize_depth(d, 1.0, v)
        trec = colorize_depth(r, 1.0, np.ones_like(v))
        theat = colorize_heat(wt)
        for t in (tin, theat):  # the reconstruction stays unmarked so that thin details show
            outline(t, thin, (255, 255, 255))
        tiles += [label_tile(tin, "input"), label_tile(trec, "reconstruction"), label_tile(theat, "weights")]
    return grid(tiles, columns=3)


def _montage_frames(ds: StoreDataset, n: int = 4, scan: int = 64) -> list[int]:
    """Up to `n` frames among the first `scan`, those with thin obstacles first."""
    picks = [i for i in range(min(scan, len(ds))) if bool((ds[i]["weight"] > 1).any())][:n]
    rest = [i for i in range(min(scan, len(ds))) if i not in picks]
    return (picks + rest)[:n]


def _write_metrics(run: Path, metrics: list[dict[str, float]]) -> None:
    tmp = run / ".metrics.csv.tmp"
    with open(tmp, "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=METRIC_FIELDS)
        wr.writeheader()
        for row in metrics:
            wr.writerow({k: row.get(k, "") for k in METRIC_FIELDS})
    os.replace(tmp, run / "metrics.csv")
    series = {"train": [m["train_loss"] for m in metrics]}
    if any(math.isfinite(m.get("val_loss", math.nan)) for m in metrics):
        series["val"] = [m.get("val_loss", math.nan) for m in metrics]
    epochs = [m["epoch"] for m in metrics]
    save_line_chart(run / "loss.png", series, x=epochs, title="seVAE loss per image", ylabel="loss", log_y=True)


# -- the loop ---------------------------------------------------------------------------------


def _loss_weights(weight: torch.Tensor, mode: str, area_scale: float, config: WeightConfig) -> torch.Tensor:
    """nu per image as the loader made it, or pooled over the batch (``--weights batch``)."""
    return weight if mode == "image" else pool_batch_weights(weight, config, area_scale=area_scale)


def _epoch_seed(seed: int, epoch: int, rank: int) -> int:
    return int(np.random.SeedSequence([seed, epoch, rank]).generate_state(1, dtype=np.uint64)[0] >> 1)


def _evaluate(
    model: nn.Module,
    loader: Any,
    size: tuple[int, int],
    ranks: Ranks,
    beta: float,
    vanilla: bool,
    precision: str = "fp32",
    weigh: Callable[[torch.Tensor], torch.Tensor] = lambda weight: weight,
) -> tuple[float, float, float]:
    device = ranks.device
    model.eval()
    sums = [0.0, 0.0, 0.0, 0.0]
    with torch.no_grad():
        for batch in loader:
            x, valid, weight = batch_to_input(batch, size, device)
            with autocast(precision, device):
                logits, mu, logvar = model(to_layout(x))
            logits, mu, logvar = logits.float(), mu.float(), logvar.float()
            nu = None if vanilla else weigh(weight)
            terms = sevae_loss(logits, x, valid, nu, mu, logvar, beta)
            n = x.shape[0]
            sums = [
                sums[0] + float(terms.total) * n,
                sums[1] + float(terms.recon) * n,
                sums[2] + float(terms.kl) * n,
                sums[3] + n,
            ]
    total, recon, kl, count = ranks.sum(sums)
    model.train()
    if count == 0:
        return math.nan, math.nan, math.nan
    return total / count, recon / count, kl / count


def train_sevae(config: SeVAEConfig, say: Callable[[str], None] | None = None) -> TrainResult:
    """Train per `config`; returns the run directory and its metrics. Raises `TrainingError`
    on a NaN or inf loss, leaving the previous epoch's checkpoint in place."""
    with process_group() as ranks:
        return _train(config, say or _silent, ranks)


def _train(config: SeVAEConfig, say: Callable[[str], None], ranks: Ranks) -> TrainResult:
    run = Path(config.out)
    if config.resume:
        config = _resume_config(config, run)
    elif (run / LAST).exists() or (run / "config.json").exists():
        raise InputError(f"{run}: already holds a run; pass --resume to continue it or choose a new --out")
    config = _resolve(config)
    # `not lr > 0`, not `lr <= 0`: NaN fails it too; beyond float32 torch's Adam cannot take it
    if config.epochs < 1 or config.batch < 1 or not 0 < config.lr <= MAX_LR or config.val_every < 1:
        raise InputError(
            f"epochs, batch, lr and val_every must be positive (got {config.epochs}, {config.batch}, {config.lr},"
            f" {config.val_every})"
        )
    if not 0 <= config.beta < math.inf:
        raise InputError(f"beta must be 0 or more and finite, got {config.beta}")
    device, distributed, is_main = ranks.device, ranks.distributed, ranks.is_main
    local_batch = ranks.local_batch(config.batch)
    size = parse_size(config.size or "")
    meta = open_store(config.store, storage_options=config.storage_options).meta
    area_scale = meta.height * meta.width / (size[0] * size[1])  # store pixels per input pixel (--weights batch)
    weighting = config.weight_config()
    weigh = functools.partial(_loss_weights, mode=config.weights, area_scale=area_scale, config=weighting)
    if not is_main:
        say = _silent

    precision = resolve_precision(config.precision, device)
    torch.manual_seed(config.seed)
    model = SeVAE(*size).to(device)
    channels_last(model)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    start_epoch = 0
    metrics: list[dict[str, float]] = []
    if config.resume:
        state = load_checkpoint(run / LAST, device)
        load_weights(model, state["model"], run / LAST)  # one line if the network changed since
        optimizer.load_state_dict(state["optimizer"])
        start_epoch = int(state["epoch"])
        metrics = [dict(m) for m in state["metrics"]]
        say(f"resuming {run} after epoch {start_epoch}")
    ranks.barrier()  # every rank has read config.json and checked --out before rank 0 writes
    if is_main:
        run.mkdir(parents=True, exist_ok=True)
        (run / "config.json").write_text(json.dumps(config.to_json(), indent=2) + "\n")
    net = ranks.wrap(model)

    train_ds = StoreDataset(
        config.store,
        config.split,
        "train",
        flip=config.flip and not config.cache,  # the cache draws its flips itself
        include_proposals=config.proposals,
        weights=weighting,
        storage_options=config.storage_options,
    )
    cache = _fill_cache(train_ds, size, is_main) if config.cache and start_epoch < config.epochs else None
    val_ds: StoreDataset | None = None
    if config.split is not None:  # without a split every frame is a training frame
        try:
            val_ds = StoreDataset(
                config.store, config.split, "val", flip=False, weights=weighting, storage_options=config.storage_options
            )
        except DataError:
            val_ds = None
    val_loader = (
        None
        if val_ds is None
        else make_loader(
            val_ds, batch_size=local_batch, workers=0, shuffle=False, seed=config.seed, distributed=distributed
        )
    )
    show_ds = (
        val_ds
        if val_ds is not None
        else StoreDataset(
            config.store, config.split, "train", flip=False, weights=weighting, storage_options=config.storage_options
        )
    )
    show = [show_ds[i] for i in _montage_frames(show_ds)] if is_main else []
    say(
        f"training {'vanilla VAE' if config.vanilla else 'seVAE'} at {config.size} on {len(train_ds)} frames"
        f"{'' if val_ds is None else f' (val {len(val_ds)})'}, {ranks.world} process(es)"
        f" ({local_batch} of each batch of {config.batch} frames per process), {device}, {precision}"
    )

    last = run / LAST
    with make_progress() as progress:
        task = progress.add_task("epoch", total=None, rate="", visible=is_main)
        for epoch in range(start_epoch, config.epochs):
            torch.manual_seed(_epoch_seed(config.seed, epoch, ranks.rank))
            # a fresh loader per epoch: its workers are seeded from the RNG just reset
            train_loader: Batches = (
                cache.epoch(
                    local_batch, seed=config.seed, epoch=epoch, rank=ranks.rank, world=ranks.world, flip=config.flip
                )
                if cache is not None
                else make_loader(
                    train_ds,
                    batch_size=local_batch,
                    workers=config.workers,
                    shuffle=True,
                    seed=config.seed,
                    epoch=epoch,
                    distributed=distributed,
                )
            )
            progress.reset(task, total=len(train_loader), description=f"epoch {epoch + 1}/{config.epochs}")
            net.train()
            sums = [0.0, 0.0, 0.0, 0.0]
            t0 = time.perf_counter()
            steps, lr = len(train_loader), config.lr
            for step, batch in enumerate(train_loader):
                lr = lr_at(epoch * steps + step, config.epochs * steps, config.lr, config.lr_schedule, config.warmup)
                set_lr(optimizer, lr)
                x, valid, weight = batch_to_input(batch, size, device)
                with autocast(precision, device):
                    logits, mu, logvar = net(to_layout(x))
                nu = None if config.vanilla else weigh(weight)
                terms = sevae_loss(logits.float(), x, valid, nu, mu.float(), logvar.float(), config.beta)
                if not ranks.all_finite(terms.total):
                    value = float(terms.total.detach())
                    raise TrainingError(_nan_message(run, last, metrics, f"loss became {value}", epoch, step))
                optimizer.zero_grad(set_to_none=True)
                terms.total.backward()
                optimizer.step()
                n = x.shape[0]
                sums = [
                    sums[0] + float(terms.total.detach()) * n,
                    sums[1] + float(terms.recon.detach()) * n,
                    sums[2] + float(terms.kl.detach()) * n,
                    sums[3] + n,
                ]
                fps = sums[3] * ranks.world / max(time.perf_counter() - t0, 1e-9)
                progress.update(task, advance=1, rate=f"loss {sums[0] / sums[3]:.1f} · {fps:.0f} frames/s")
            seconds = time.perf_counter() - t0
            total, recon, kl, count = ranks.sum(sums)
            v_total, v_recon, v_kl = (
                (math.nan, math.nan, math.nan)
                if val_loader is None or ((epoch + 1) % config.val_every and epoch + 1 < config.epochs)
                else _evaluate(net, val_loader, size, ranks, config.beta, config.vanilla, precision, weigh)
            )
            row = {
                "epoch": float(epoch + 1),
                "train_loss": total / count,
                "train_recon": recon / count,
                "train_kl": kl / count,
                "val_loss": v_total,
                "val_recon": v_recon,
                "val_kl": v_kl,
                "frames_per_s": count / seconds,
                "seconds": seconds,
                "lr": lr,
            }
            metrics.append(row)
            if not ranks.finite_weights(model):
                raise TrainingError(_nan_message(run, last, metrics[:-1], "the weights became non-finite", epoch, step))
            if is_main:
                save_checkpoint(
                    last,
                    {
                        "epoch": epoch + 1,
                        "config": config.to_json(),
                        "model_config": config.model_config().to_dict(),
                        "model": model.state_dict(),
                        "optimizer": optimizer.state_dict(),
                        "metrics": metrics,
                    },
                )
                _write_metrics(run, metrics)
                _save_montage(run / f"recon_epoch{epoch + 1:03d}.png", model, show, size, device)
                say(
                    f"epoch {epoch + 1}/{config.epochs}: loss {row['train_loss']:.2f} (recon {row['train_recon']:.2f},"
                    f" kl {row['train_kl']:.2f}), val {v_total:.2f}, {row['frames_per_s']:.0f} frames/s"
                )
    return TrainResult(run=run, checkpoint=last, epochs=config.epochs, metrics=metrics)


def _fill_cache(dataset: StoreDataset, size: tuple[int, int], visible: bool) -> InputCache:
    with make_progress() as progress:
        task = progress.add_task("caching frames", total=len(dataset), rate="", visible=visible)
        return InputCache(dataset, size, on_read=lambda n: progress.update(task, advance=n))


def _silent(_message: str) -> None:
    return None


def _nan_message(run: Path, last: Path, metrics: list[dict[str, float]], what: str, epoch: int, step: int) -> str:
    if last.exists():
        done = int(metrics[-1]["epoch"]) if metrics else 0
        kept = f"the last good checkpoint {last} (after epoch {done}) is kept"
    else:
        kept = "no checkpoint had been written yet"
    return f"{run}: {what} at epoch {epoch + 1}, step {step + 1}; training stopped and {kept}. Try a lower --lr."


def _save_montage(
    path: Path, model: SeVAE, items: list[dict[str, torch.Tensor]], size: tuple[int, int], device: torch.device
) -> None:
    if not items:
        return
    batch = {k: torch.stack([it[k] for it in items]) for k in ("depth", "valid", "weight")}
    x, valid, weight = batch_to_input(batch, size, device)
    was_training = model.training
    model.eval()
    recon = model.reconstruct(x)
    model.train(was_training)
    sheet = montage(
        x[:, 0].cpu().numpy(), valid[:, 0].cpu().numpy(), weight[:, 0].cpu().numpy(), recon[:, 0].cpu().numpy()
    )
    bar = figures.scale_bar(sheet.shape[1], figures.depth_lut(), 0.0, 1.0, "depth / max depth (model input)")
    figures.save_image(
        path,
        np.concatenate([sheet, bar], axis=0),
        title=f"seVAE reconstructions, {path.stem.removeprefix('recon_')}",
        description="rows of input / reconstruction / loss weights ν (thin pixels outlined)",
    )
