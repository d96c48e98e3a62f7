"""Training the CPN on d' = (μ_t, s_t, a_{t:t+T}, c_{t+1:t+T}): one readable loop.

Latents of the episode frames (and of their mirrored images, for flipped datapoints) come
from the frozen seVAE encoder, computed once and kept in the store. Datapoints are split
into train and validation by episode, so no episode is on both sides. The run directory
holds ``config.json``, ``metrics.csv``, ``loss.png``, ``val_steps.png`` (per horizon step:
BCE, precision, recall, F1 at 0.5, ROC-AUC), ``last.pt`` and ``best.pt``. ``precision``
``bf16`` runs the forward pass under bf16 autocast (``auto``: where the hardware multiplies
bf16 natively); the loss, Adam's state and the checkpoints stay fp32, and the end-to-end
ResNet-8 runs channels-last (`depthkit.models.precision`).

Under ``torchrun`` every rank holds the datapoints (they are small) and takes its share of
each global batch of ``batch`` datapoints in the one-process order; DDP averages the
weighted gradients (`depthkit.train.distributed`), so the run follows the one-process run
up to rounding (and, end-to-end, per-rank batch norm). Rank 0 encodes missing latents before
the others read them, validates and writes.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from depthkit.episodes.build import load_datapoints
from depthkit.errors import InputError
from depthkit.models.checkpoint import load_checkpoint, save_checkpoint
from depthkit.models.cpn import CPNConfig, cpn_loss
from depthkit.models.input import depth_to_input
from depthkit.models.latents import EPISODE_LATENT_ARRAYS, ensure_episode_latents, latents_precision
from depthkit.models.load import make_cpn
from depthkit.models.precision import autocast, channels_last, resolve_precision, to_layout
from depthkit.models.sevae import parse_size
from depthkit.progress import make_progress
from depthkit.store import format as fmt
from depthkit.store import open_store
from depthkit.store.schema import validate
from depthkit.train.curves import save_line_chart
from depthkit.train.distributed import MAX_LR, Ranks, process_group
from depthkit.train.errors import TrainingError
from depthkit.train.schedule import check_schedule, lr_at, set_lr

__all__ = [
    "CPNTrainConfig",
    "image_datapoints",
    "latent_datapoints",
    "roc_auc",
    "step_metrics",
    "train_cpn",
    "validation_mask",
]


@dataclass(frozen=True)
class CPNTrainConfig:
    store: str
    datapoints: str
    vae: str | None
    out: str
    epochs: int = 30
    batch: int = 64
    lr: float = 5e-5
    val: float = 0.2
    seed: int = 0
    resume: bool = False
    end_to_end: bool = False  # the ORACLE baseline: ResNet-8 on the depth image instead of the latent
    size: str | None = None  # end-to-end input size, e.g. "135x240"; default the store's
    blind: bool = False  # ablation: the latent input is zeros, so only state and actions inform it
    precision: str = "auto"  # auto | fp32 | bf16 autocast (loss, optimiser and checkpoints fp32)
    lr_schedule: str = "constant"  # constant | cosine (to 0 at the last epoch), after `warmup` steps
    warmup: int = 0  # optimiser steps of linear warm-up
    # how an object-store `store` is reached: never written to config.json or checkpoints
    storage_options: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        # `not 0 < x`, not `x <= 0`: NaN fails it too; beyond float32 torch's Adam cannot take it
        if not 0 < self.lr <= MAX_LR:
            raise InputError(f"--lr must be positive and at most {MAX_LR:g}, got {self.lr}")
        if not 0 < self.val < 1:
            raise InputError(f"--val must be between 0 and 1, got {self.val}")
        if self.epochs < 1 or self.batch < 1:
            raise InputError(f"--epochs and --batch must be at least 1, got {self.epochs} and {self.batch}")
        check_schedule(self.lr_schedule, self.warmup)

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        del out["storage_options"]
        return out

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> CPNTrainConfig:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in obj.items() if k in names})


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve (Mann-Whitney, ties counted half); NaN with one class only."""
    labels = labels.astype(bool)
    n_pos, n_neg = int(labels.sum()), int((~labels).sum())
    if n_pos == 0 or n_neg == 0:
        return math.nan
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores))
    sorted_scores = scores[order]
    # average ranks over ties
    _, first, counts = np.unique(sorted_scores, return_index=True, return_counts=True)
    avg = first + (counts + 1) / 2.0
    ranks[order] = np.repeat(avg, counts)
    return float((ranks[labels].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def step_metrics(probs: np.ndarray, labels: np.ndarray) -> dict[str, list[float]]:
    """Per horizon step: BCE, precision, recall, F1 at 0.5, ROC-AUC."""
    eps = 1e-7
    p = np.clip(probs, eps, 1 - eps)
    out: dict[str, list[float]] = {"bce": [], "precision": [], "recall": [], "f1": [], "auc": []}
    for j in range(labels.shape[1]):
        y, q = labels[:, j] > 0.5, p[:, j]
        out["bce"].append(float(-(y * np.log(q) + (~y) * np.log(1 - q)).mean()))
        pred = q >= 0.5
        tp = float((pred & y).sum())
        precision = tp / pred.sum() if pred.sum() else math.nan
        recall = tp / y.sum() if y.sum() else math.nan
        out["precision"].append(precision)
        out["recall"].append(recall)
        out["f1"].append(2 * precision * recall / (precision + recall) if precision + recall > 0 else math.nan)
        out["auc"].append(roc_auc(q, y))
    return out


BLIND_LATENT = 128  # the latent width a blind CPN is built with (the seVAE's J)


def latent_datapoints(
    store_path: str,
    datapoints: str,
    vae: str | None,
    storage_options: dict[str, Any] | None = None,
    *,
    encode: bool = True,
) -> dict[str, np.ndarray]:
    """d' as arrays: latent (m, J), state, actions, labels, and the episode key of each row.

    Without `vae` the latents are zeros (the blind ablation) and the store is only read;
    with ``encode=False`` the latents must be in the store already.
    """
    store = open_store(store_path, "a" if vae and encode else "r", storage_options)
    if vae and encode:
        ensure_episode_latents(store, vae)
    dp, attrs = load_datapoints(store, datapoints)
    shards = [store.shard(sid, fmt.EPISODES) for sid in attrs["shards"]]
    episodes = [np.asarray(s.array("episode")[:]) for s in shards]
    if vae:
        lat = [{n: np.asarray(s.array(n)[:]) for n in EPISODE_LATENT_ARRAYS} for s in shards]
        latent = np.stack(
            [
                lat[e][EPISODE_LATENT_ARRAYS[int(f)]][fr]
                for e, fr, f in zip(dp.episode, dp.frame, dp.flipped, strict=True)
            ]
        )
    else:
        latent = np.zeros((len(dp.episode), BLIND_LATENT), np.float32)
    key = np.array([e * 100_000 + episodes[e][fr] for e, fr in zip(dp.episode, dp.frame, strict=True)])
    return {
        "latent": latent.astype(np.float32),
        "state": dp.state,
        "actions": dp.actions,
        "labels": dp.labels,
        "episode_key": key,
    }


def image_datapoints(
    store_path: str, datapoints: str, size: tuple[int, int] | None, storage_options: dict[str, Any] | None = None
) -> dict[str, np.ndarray]:
    """d with images: every referenced episode frame once, as model input at `size`; rows index them."""
    store = open_store(store_path, storage_options=storage_options)
    dp, attrs = load_datapoints(store, datapoints)
    meta = store.meta
    size = size or (meta.height, meta.width)
    keys = dp.episode.astype(np.int64) * 10_000_000 + dp.frame
    uniq, inverse = np.unique(keys, return_inverse=True)
    images = np.zeros((len(uniq), 1, *size), np.float16)
    for e in np.unique(uniq // 10_000_000):
        shard = store.shard(attrs["shards"][int(e)], fmt.EPISODES)
        sel = np.flatnonzero(uniq // 10_000_000 == e)
        frames = uniq[sel] % 10_000_000
        for k in range(0, len(sel), 256):
            part = frames[k : k + 256]
            raw = {n: np.stack([np.asarray(shard.array(n)[int(f)]) for f in part]) for n in ("depth", "valid")}
            d = depth_to_input(
                raw["depth"], raw["valid"], depth_unit_m=meta.depth_unit_m, max_depth_m=meta.max_depth_m, size=size
            )
            images[sel[k : k + 256]] = d.numpy().astype(np.float16)
    episodes = [np.asarray(store.shard(sid, fmt.EPISODES).array("episode")[:]) for sid in attrs["shards"]]
    key = np.array([e * 100_000 + episodes[e][fr] for e, fr in zip(dp.episode, dp.frame, strict=True)])
    return {
        "images": images,
        "image_index": inverse.astype(np.int64),
        "flipped": dp.flipped,
        "state": dp.state,
        "actions": dp.actions,
        "labels": dp.labels,
        "episode_key": key,
    }


class _Inputs:
    """The first CPN input of a batch: latents, or images (mirrored where the datapoint is flipped)."""

    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        self.end_to_end = "images" in arrays
        if self.end_to_end:
            self.images = torch.from_numpy(arrays["images"])
            self.index = torch.from_numpy(arrays["image_index"])
            self.flipped = torch.from_numpy(arrays["flipped"].astype(bool))
        else:
            self.latent = torch.from_numpy(arrays["latent"]).float()

    def __call__(self, rows: torch.Tensor) -> torch.Tensor:
        """Inputs for `rows` (a CPU index), on the CPU."""
        if not self.end_to_end:
            return self.latent[rows]
        img = self.images[self.index[rows]].float()
        flip = self.flipped[rows]
        if flip.any():
            img[flip] = torch.flip(img[flip], dims=(-1,))
        return img


def validation_mask(keys: np.ndarray, val: float, seed: int) -> np.ndarray:
    """True for validation rows: whole episodes by a seeded hash."""
    uniq = np.unique(keys)
    is_val = {int(k): int(hashlib.sha256(f"{seed}:{k}".encode()).hexdigest()[:8], 16) / 16**8 < val for k in uniq}
    if len(uniq) > 1 and not any(is_val.values()):
        is_val[int(uniq[-1])] = True
    if len(uniq) > 1 and all(is_val.values()):
        is_val[int(uniq[0])] = False
    return np.array([is_val[int(k)] for k in keys])


def _forward(
    model: torch.nn.Module,
    inputs: _Inputs,
    data: dict[str, torch.Tensor],
    rows: torch.Tensor,
    precision: str,
    device: torch.device,
) -> torch.Tensor:
    """Logits (B, T) in fp32 on `device` for the datapoints `rows`, the forward pass at `precision`."""
    x, state, actions = (t.to(device) for t in (inputs(rows), data["state"][rows], data["actions"][rows]))
    with autocast(precision, device):
        logits = model(to_layout(x), state, actions)
    return logits.float()


def _predict(
    model: torch.nn.Module,
    inputs: _Inputs,
    data: dict[str, torch.Tensor],
    idx: np.ndarray,
    chunk: int,
    precision: str = "fp32",
    device: torch.device = torch.device("cpu"),  # noqa: B008 (an immutable default)
) -> np.ndarray:
    model.eval()
    out = []
    with torch.no_grad():
        for k in range(0, len(idx), chunk):
            b = torch.from_numpy(idx[k : k + chunk])
            out.append(torch.sigmoid(_forward(model, inputs, data, b, precision, device)).cpu().numpy())
    model.train()
    return np.concatenate(out) if out else np.zeros((0, data["labels"].shape[1]))


def train_cpn(config: CPNTrainConfig, say: Callable[[str], None] | None = None) -> Path:
    """Train per `config`; returns the run directory. Under torchrun: on every rank, together.

    The CPN trains on the CPU (its batches are small), so several ranks meet over gloo."""
    with process_group(use_cuda=False) as ranks:
        return _train(config, say or _silent, ranks)


def _silent(_message: str) -> None:
    return None


def _train(config: CPNTrainConfig, say: Callable[[str], None], ranks: Ranks) -> Path:
    if not ranks.is_main:
        say = _silent
    device = ranks.device
    run = Path(config.out)
    validate(config.to_json(), "cpn-config.schema.json", None, str(run / "config.json"))
    if not config.resume and ((run / "last.pt").exists() or (run / "config.json").exists()):
        raise TrainingError(f"{run}: already holds a run; pass --resume to continue it or choose a new --out")
    size: tuple[int, int] | None = None
    latent_precision: str | None = None  # the precision the episode latents were encoded with
    if config.blind and (config.end_to_end or config.vae):
        raise TrainingError(f"{run}: --blind trains on state and actions only: give neither --vae nor --end-to-end")
    if config.end_to_end:
        size = parse_size(config.size) if config.size else None
        arrays = image_datapoints(config.store, config.datapoints, size, config.storage_options)
        size = tuple(arrays["images"].shape[-2:])
        model_config: dict[str, Any] = CPNConfig().to_dict()
    else:
        if not config.vae and not config.blind:
            raise TrainingError(
                f"{run}: --vae CKPT is needed (or --end-to-end for the baseline, --blind for the ablation)"
            )
        if config.vae and ranks.is_main:
            ensure_episode_latents(open_store(config.store, "a", config.storage_options), config.vae)
        ranks.barrier()  # the latents are in the store before any rank reads them
        arrays = latent_datapoints(config.store, config.datapoints, config.vae, config.storage_options, encode=False)
        model_config = CPNConfig(latent=arrays["latent"].shape[1]).to_dict()
        if config.vae:
            latent_precision = latents_precision(open_store(config.store, storage_options=config.storage_options))
    is_val = validation_mask(arrays["episode_key"], config.val, config.seed)
    train_idx, val_idx = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    if len(train_idx) == 0:
        raise TrainingError(f"{config.store}: datapoints {config.datapoints!r} leave nothing to train on")
    inputs = _Inputs(arrays)
    data = {k: torch.from_numpy(np.ascontiguousarray(arrays[k])).float() for k in ("state", "actions", "labels")}
    precision = resolve_precision(config.precision, device)
    torch.manual_seed(config.seed)
    model = make_cpn(config.end_to_end, size, model_config).to(device)
    if config.end_to_end:
        channels_last(model)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    metrics: list[dict[str, float]] = []
    start_epoch = 0
    last = run / "last.pt"
    if config.resume and last.is_file():
        state = load_checkpoint(last, kind="cpn")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        metrics = list(state["metrics"])
        start_epoch = int(state["epoch"])
        torch.set_rng_state(state["torch_rng"])
    net = ranks.wrap(model)
    ranks.barrier()  # every rank has checked --out and read last.pt before rank 0 writes
    if ranks.is_main:
        run.mkdir(parents=True, exist_ok=True)
        (run / "config.json").write_text(json.dumps(config.to_json(), indent=2))
    base_rate = float(data["labels"][torch.from_numpy(train_idx)].mean())
    best = math.inf
    with make_progress() as progress:
        task = progress.add_task("train cpn", total=config.epochs, rate="", visible=ranks.is_main)
        progress.update(task, completed=start_epoch)
        for epoch in range(start_epoch, config.epochs):
            gen = torch.Generator().manual_seed(config.seed * 1000 + epoch)
            order = train_idx[torch.randperm(len(train_idx), generator=gen).numpy()]
            total, count = 0.0, 0.0
            steps = math.ceil(len(order) / config.batch)
            for k in range(0, len(order), config.batch):
                step = epoch * steps + k // config.batch
                set_lr(opt, lr_at(step, config.epochs * steps, config.lr, config.lr_schedule, config.warmup))
                mine, weight = ranks.share(order[k : k + config.batch])  # all of it on one rank
                b = torch.from_numpy(mine)
                loss = cpn_loss(_forward(net, inputs, data, b, precision, device), data["labels"][b].to(device))
                if not ranks.all_finite(loss):
                    raise TrainingError(
                        f"{run}: loss became {float(loss)} at epoch {epoch + 1}; the last good checkpoint is {last}"
                    )
                opt.zero_grad(set_to_none=True)
                (loss if weight == 1.0 else loss * weight).backward()
                opt.step()
                if weight > 0:
                    total += float(loss.detach()) * len(b)
                    count += len(b)
            total, count = ranks.sum([total, count])
            row: dict[str, float] = {"epoch": epoch + 1, "train_bce": total / count}
            if not ranks.finite_weights(model):  # every rank, before rank 0 writes the checkpoint
                raise TrainingError(
                    f"{run}: the weights became non-finite in epoch {epoch + 1}; the last good checkpoint is {last}. "
                    "Try a lower --lr."
                )
            if not ranks.is_main:  # rank 0 validates and writes; the others go on to the next epoch
                metrics.append(row)
                continue
            if len(val_idx):
                probs = _predict(model, inputs, data, val_idx, 256 if config.end_to_end else 4096, precision, device)
                labels = arrays["labels"][val_idx]
                per = step_metrics(probs, labels)
                const = step_metrics(np.full_like(probs, base_rate), labels)["bce"]
                row |= {
                    "val_bce": float(np.mean(per["bce"])),
                    "val_auc_min": _nan_safe(np.nanmin, per["auc"]),
                    "val_f1": _nan_safe(np.nanmean, per["f1"]),
                    "base_rate_bce": float(np.mean(const)),
                }
                save_line_chart(
                    run / "val_steps.png",
                    {k: per[k] for k in ("bce", "precision", "recall", "f1", "auc")},
                    x=list(range(1, labels.shape[1] + 1)),
                    xlabel="horizon step",
                    ylabel="value",
                    title=f"CPN validation metrics per horizon step, epoch {epoch + 1}",
                )
                (run / "val_steps.json").write_text(json.dumps(per))
            metrics.append(row)
            state = {
                "epoch": epoch + 1,
                "config": config.to_json(),
                "model_config": model_config,
                "end_to_end": config.end_to_end,
                "blind": config.blind,
                "input_size": list(size) if size else None,
                "latent_precision": latent_precision,  # what flights encode with (`eval nav`)
                "model": model.state_dict(),
                "optimizer": opt.state_dict(),
                "metrics": metrics,
                "torch_rng": torch.get_rng_state(),
            }
            save_checkpoint(last, state, kind="cpn")
            score = row.get("val_bce", row["train_bce"])
            if score < best:
                best = score
                save_checkpoint(run / "best.pt", state, kind="cpn")
            _write_metrics(run, metrics)
            progress.update(task, completed=epoch + 1, rate=f"bce {row.get('val_bce', row['train_bce']):.3f}")
    say(
        f"run {run}: {len(metrics)} epochs; "
        + ", ".join(f"{k} {v:.4g}" for k, v in metrics[-1].items() if k != "epoch")
    )
    return run


def _nan_safe(reduce: Callable[[np.ndarray], Any], values: list[float]) -> float:
    arr = np.asarray(values, np.float64)
    return float(reduce(arr)) if np.isfinite(arr).any() else math.nan


def _write_metrics(run: Path, metrics: list[dict[str, float]]) -> None:
    keys = sorted({k for m in metrics for k in m}, key=lambda k: (k != "epoch", k))
    with open(run / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(metrics)
    series = {k: [m.get(k, math.nan) for m in metrics] for k in ("train_bce", "val_bce", "base_rate_bce")}
    epochs = [m["epoch"] for m in metrics]
    save_line_chart(run / "loss.png", series, x=epochs, title="CPN binary cross-entropy", ylabel="BCE")
