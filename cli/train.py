"""``depthkit train sevae``, ``depthkit eval recon``, ``depthkit encode`` and ``depthkit export-model``."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from cli.common import (
    AT_LEAST_1,
    BATCH,
    MAX_WORKERS,
    NON_NEGATIVE,
    POSITIVE,
    SEED,
    Bounds,
    SchedulerArg,
    StorageOptionArg,
    WorkersArg,
    add_command,
    is_side,
    parallel,
    run_batch,
    say,
    storage_options,
)

__all__ = ["NprocArg", "register"]

NprocArg = Annotated[
    int,
    typer.Option(
        help="Training processes on this machine: runs the command again under torchrun"
        " (DDP: gloo on CPUs, NCCL on GPUs)"
    ),
    Bounds(1, MAX_WORKERS),
]


def sevae(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    out: Annotated[Path, typer.Option(help="Run directory (config, metrics, pictures, checkpoints)")],
    split: Annotated[str | None, typer.Option(help="Split name (see 'depthkit split')  [default: default]")] = None,
    epochs: Annotated[
        int | None, typer.Option(help="Epochs in all (--resume: up to)  [default: 40]"), AT_LEAST_1
    ] = None,
    batch: Annotated[
        int | None,
        typer.Option(help="Frames per step, all processes together (split over --nproc)  [default: 64]"),
        BATCH,
    ] = None,
    lr: Annotated[float | None, typer.Option(help="Adam learning rate  [default: 1e-4]"), POSITIVE] = None,
    beta: Annotated[
        float | None, typer.Option(help="KL weight beta, scaled by J/(H*W)  [default: 1]"), NON_NEGATIVE
    ] = None,
    vanilla: Annotated[bool, typer.Option("--vanilla", help="Unweighted loss (nu = 1): the vanilla VAE")] = False,
    size: Annotated[str | None, typer.Option(help="Model input HxW, e.g. 135x240  [default: the store's]")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of init, order, flips  [default: 0]"), SEED] = None,
    workers: Annotated[
        int | None, typer.Option(help="DataLoader worker processes  [default: 2]"), Bounds(0, MAX_WORKERS)
    ] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the run in --out from last.pt")] = False,
    flip: Annotated[bool, typer.Option("--flip", help="Mirror training images at random (the paper does not)")] = False,
    precision: Annotated[
        str | None,
        typer.Option(
            help="auto | fp32 | bf16 autocast (auto: bf16 where the hardware has bf16 units)  [default: auto]"
        ),
    ] = None,
    val_every: Annotated[
        int | None, typer.Option(help="Validate after every N-th epoch and after the last  [default: 1]"), AT_LEAST_1
    ] = None,
    cache: Annotated[
        bool,
        typer.Option("--cache", help="Hold the training frames in memory at the input size (H*W*9 bytes per frame)"),
    ] = False,
    weights: Annotated[
        str | None,
        typer.Option(
            help="batch | image: thin-pixel weights pooled per batch or per image (the paper)  [default: batch]"
        ),
    ] = None,
    lr_schedule: Annotated[
        str | None, typer.Option(help="constant | cosine (to 0 at the last epoch)  [default: constant]")
    ] = None,
    warmup: Annotated[
        int | None, typer.Option(help="Optimiser steps of linear learning-rate warm-up  [default: 0]"), NON_NEGATIVE
    ] = None,
    proposals: Annotated[
        bool,
        typer.Option("--proposals", help="Weigh proposals (label auto --propose) as thin on frames without labels"),
    ] = False,
    w_const: Annotated[
        float | None, typer.Option(help="Weighting W_const of nu = max(W_const/p_k, nu_min)  [default: 6000]"), POSITIVE
    ] = None,
    nu_min: Annotated[float | None, typer.Option(help="Weighting nu_min  [default: 15]"), POSITIVE] = None,
    p_min: Annotated[
        int | None,
        typer.Option(help="Thin instances of at most p_min store pixels weigh 1  [default: 40]"),
        NON_NEGATIVE,
    ] = None,
    storage_option: StorageOptionArg = None,
    nproc: NprocArg = 1,
) -> None:
    """Train the seVAE (or with --vanilla the vanilla VAE) on the train side of a split.

    With --resume the run's own config.json supplies every option not given again."""
    from depthkit.train import SeVAEConfig, resume_config, train_sevae
    from depthkit.train.distributed import is_main_process, relaunch

    if nproc != 1:
        raise typer.Exit(relaunch(nproc, sys.argv[1:]))

    given = {
        "split": split,
        "epochs": epochs,
        "batch": batch,
        "lr": lr,
        "beta": beta,
        "size": size,
        "seed": seed,
        "workers": workers,
        "precision": precision,
        "val_every": val_every,
        "weights": weights,
        "lr_schedule": lr_schedule,
        "warmup": warmup,
        "w_const": w_const,
        "nu_min": nu_min,
        "p_min": p_min,
    }
    changes: dict[str, Any] = {k: v for k, v in given.items() if v is not None}
    if vanilla:
        changes["vanilla"] = True
    if flip:
        changes["flip"] = True
    if cache:
        changes["cache"] = True
    if proposals:
        changes["proposals"] = True
    changes["storage_options"] = storage_options(storage_option)
    config = resume_config(out, store=store, **changes) if resume else SeVAEConfig(store=store, out=str(out), **changes)
    result = train_sevae(config, say=say)
    if is_main_process():
        say(f"checkpoint: {result.checkpoint}")


def recon(
    store: Annotated[str, typer.Argument(help="Store path or URL")],
    checkpoint: Annotated[list[Path] | None, typer.Option(help="A model checkpoint (repeatable)")] = None,
    split: Annotated[str, typer.Option(help="Split name")] = "default",
    side: Annotated[str, typer.Option(help="train or val")] = "val",
    fft: Annotated[
        bool, typer.Option("--fft", help="Include the FFT baseline (64 complex coefficients = 128 reals)")
    ] = False,
    out: Annotated[Path | None, typer.Option(help="Folder for recon.csv, recon.md and recon.png")] = None,
    size: Annotated[str | None, typer.Option(help="HEIGHTxWIDTH when only --fft is given")] = None,
    rrd: Annotated[
        Path | None, typer.Option(help="Also write input and reconstructions to this .rrd file (depthkit[view])")
    ] = None,
    storage_option: StorageOptionArg = None,
) -> None:
    """Reconstruction MSE per source group, whole image and thin-obstacle pixels (the paper's Table I)."""
    from contextlib import nullcontext

    from depthkit.errors import InputError
    from depthkit.eval import evaluate_recon

    if not is_side(side):
        raise InputError(f"--side must be train or val, got {side!r}")
    if rrd is not None:
        from depthkit.view.recon import record_recon

    options = storage_options(storage_option)
    with record_recon(store, rrd, storage_options=options) if rrd is not None else nullcontext() as recorder:
        result = evaluate_recon(
            store,
            split=split,
            side=side,
            checkpoints=checkpoint or [],
            fft=fft,
            out=out,
            size=size,
            say=say,
            on_batch=recorder,
            storage_options=options,
        )
    for f in [*result.files, *([rrd] if rrd is not None else [])]:
        say(f"wrote {f}")


def encode(
    store: Annotated[str, typer.Argument(help="Store path or URL (writable)")],
    checkpoint: Annotated[Path, typer.Option(help="seVAE checkpoint")],
    batch: Annotated[int, typer.Option(help="Frames per forward pass"), BATCH] = 64,
    precision: Annotated[str, typer.Option(help="auto | fp32 | bf16 autocast")] = "auto",
    storage_option: StorageOptionArg = None,
    workers: WorkersArg = None,
    scheduler: SchedulerArg = None,
) -> None:
    """Write each frame's latent mean mu into the store (array 'latent_mu', per shard, atomically)."""
    from depthkit.models.latents import encode_store

    options = storage_options(storage_option)
    if parallel(workers, scheduler):
        from depthkit.models.latents import encode_one, encode_tasks

        # one shard per task on the workers' CPUs (a GPU run encodes here, without the flags)
        tasks = encode_tasks(store, checkpoint, batch=batch, precision=precision, storage_options=options)
        run_batch(
            encode_one,
            tasks,
            workers=workers,
            scheduler=scheduler,
            label=lambda t: t.shard_id,
            what="shard",
            describe=lambda s: f"{s['frames']} latents",
        )
        return
    from depthkit.progress import make_progress
    from depthkit.store import open_store

    total = sum(sh.n_frames for sh in open_store(store, storage_options=options).shards())
    with make_progress() as progress:
        task = progress.add_task("encode", total=total, rate="frames")
        done = dict(
            encode_store(
                store,
                checkpoint,
                batch=batch,
                precision=precision,
                storage_options=options,
                advance=lambda n: progress.advance(task, n),
            )
        )
    say(f"{store}: latents of {sum(done.values())} frames in {len(done)} shards")


def export_model(
    checkpoint: Annotated[Path, typer.Argument(help="seVAE or CPN checkpoint")],
    out: Annotated[Path, typer.Argument(help="ONNX file to write (encoder: depth -> mu; CPN: -> probabilities)")],
    torchscript: Annotated[bool, typer.Option("--torchscript", help="Also write OUT.pt (TorchScript)")] = False,
) -> None:
    """Export the seVAE encoder or the CPN to ONNX and check it against PyTorch on random input."""
    from depthkit.models.export import export_model as export

    report = export(checkpoint, out, torchscript=torchscript)
    say(f"wrote {report.onnx} (max |onnx - torch| = {report.max_abs_diff:.2e})")
    if report.torchscript is not None:
        say(f"wrote {report.torchscript}")


def register(app: typer.Typer) -> None:
    """Add ``train sevae``, ``eval recon``, ``encode`` and ``export-model`` to `app`."""
    add_command(app, "train sevae", sevae)
    add_command(app, "eval recon", recon)
    add_command(app, "encode", encode)
    add_command(app, "export-model", export_model)
