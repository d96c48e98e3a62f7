"""``depthkit train cpn`` and ``depthkit eval nav``."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from cli.common import (
    AT_LEAST_1,
    BATCH,
    FRACTION,
    NON_NEGATIVE,
    POSITIVE,
    SEED,
    SPEED,
    WORKERS,
    StorageOptionArg,
    add_command,
    say,
    storage_options,
)
from cli.train import NprocArg

__all__ = ["register"]

PRESETS = ("sparse", "medium", "dense")


def cpn(
    store: Annotated[str, typer.Argument(help="Store (path or URL) with episodes and datapoints")],
    out: Annotated[Path, typer.Option(help="Run directory")],
    datapoints: Annotated[str, typer.Option(help="Datapoint set (see 'depthkit episodes build')")] = "default",
    vae: Annotated[str | None, typer.Option(help="seVAE checkpoint: its frozen encoder gives the latents")] = None,
    end_to_end: Annotated[bool, typer.Option("--end-to-end", help="The baseline: ResNet-8 on depth images")] = False,
    blind: Annotated[
        bool, typer.Option("--blind", help="Ablation: state and actions only (zeros for the latent)")
    ] = False,
    size: Annotated[str | None, typer.Option(help="End-to-end input HxW, e.g. 135x240")] = None,
    epochs: Annotated[int, typer.Option(help="Epochs in all (--resume: up to)"), AT_LEAST_1] = 30,
    batch: Annotated[int, typer.Option(help="Datapoints per step, all processes together"), BATCH] = 64,
    lr: Annotated[float, typer.Option(help="Adam learning rate"), POSITIVE] = 5e-5,
    val: Annotated[float, typer.Option(help="Fraction of episodes for validation"), FRACTION] = 0.2,
    seed: Annotated[int, typer.Option(help="Seed"), SEED] = 0,
    resume: Annotated[bool, typer.Option("--resume", help="Continue from --out/last.pt")] = False,
    precision: Annotated[
        str, typer.Option(help="auto | fp32 | bf16 autocast (auto: bf16 where it is native)")
    ] = "auto",
    lr_schedule: Annotated[str, typer.Option(help="constant | cosine (to 0 at the last epoch)")] = "constant",
    warmup: Annotated[int, typer.Option(help="Optimiser steps of linear learning-rate warm-up"), NON_NEGATIVE] = 0,
    storage_option: StorageOptionArg = None,
    nproc: NprocArg = 1,
) -> None:
    """Train the CPN on d' (latents, states, action sequences, labels), or the end-to-end baseline."""
    from depthkit.errors import InputError
    from depthkit.train.cpn import CPNTrainConfig, train_cpn
    from depthkit.train.distributed import is_main_process, relaunch

    if nproc != 1:
        raise typer.Exit(relaunch(nproc, sys.argv[1:]))

    if sum((end_to_end, vae is not None, blind)) != 1:
        raise InputError(
            f"{out}: give one of --vae CKPT (the CPN), --end-to-end (the baseline) or --blind (the ablation)"
        )
    cfg = CPNTrainConfig(
        store=store,
        datapoints=datapoints,
        vae=vae,
        out=str(out),
        epochs=epochs,
        batch=batch,
        lr=lr,
        val=val,
        seed=seed,
        resume=resume,
        end_to_end=end_to_end,
        blind=blind,
        size=size,
        precision=precision,
        lr_schedule=lr_schedule,
        warmup=warmup,
        storage_options=storage_options(storage_option),
    )
    run = train_cpn(cfg, say=say)
    if is_main_process():
        say(f"checkpoints: {run / 'last.pt'}, {run / 'best.pt'}")


def nav(
    cpn: Annotated[str, typer.Option(help="CPN checkpoint (end-to-end baseline: without --vae)")],
    vae: Annotated[str | None, typer.Option(help="seVAE checkpoint whose encoder feeds the CPN")] = None,
    name: Annotated[str | None, typer.Option(help="Method name in the table")] = None,
    preset: Annotated[str, typer.Option(help="sparse, medium, dense or all")] = "all",
    runs: Annotated[int, typer.Option(help="Runs per preset"), AT_LEAST_1] = 20,
    distance: Annotated[float, typer.Option(help="Course length (m)"), POSITIVE] = 150.0,
    speed: Annotated[float, typer.Option(help="Forward speed (m/s)"), SPEED] = 1.0,
    seed: Annotated[int, typer.Option(help="Seed of worlds and starts"), SEED] = 0,
    out: Annotated[Path, typer.Option(help="Folder for the table and pictures")] = Path("nav-eval"),
    sensor_noise: Annotated[
        bool, typer.Option(help="The sim's sensor noise on the flight camera (as ingest sim --sensor-noise)")
    ] = False,
    workers: Annotated[int, typer.Option(help="Runs in parallel processes"), WORKERS] = 1,
    threshold: Annotated[float, typer.Option(help="Planner: safe when the score is at most this"), POSITIVE] = 0.5,
    neighbours: Annotated[
        int, typer.Option(help="Planner: yaw neighbours on each side that must be safe too"), NON_NEGATIVE
    ] = 0,
    precision: Annotated[str, typer.Option(help="auto | fp32 | bf16 autocast for the encoder and the CPN")] = "auto",
    rrd: Annotated[
        Path | None, typer.Option(help="Also write every run to this .rrd file for the Rerun viewer (depthkit[view])")
    ] = None,
) -> None:
    """Closed-loop flights through fresh worlds: success %, collisions per section (Table II)."""
    from depthkit.errors import InputError
    from depthkit.navigation.evaluate import Method, evaluate_nav
    from depthkit.navigation.run import NavConfig

    presets = list(PRESETS) if preset == "all" else [preset]
    if any(p not in PRESETS for p in presets):
        raise InputError(f"--preset must be sparse, medium, dense or all, got {preset!r}")
    if runs < 1 or distance <= 0 or speed <= 0 or threshold <= 0:
        raise InputError("--runs, --distance, --speed and --threshold must be positive")
    if neighbours < 0:
        raise InputError(f"--neighbours must be 0 or more, got {neighbours}")
    if workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    for path in (cpn, vae):
        if path is not None and path != "oracle" and not Path(path).is_file():
            raise InputError(f"{path}: no such checkpoint")
    method = Method(name or ("seVAE-CPN" if vae else "end-to-end"), cpn, vae, precision)
    evaluate_nav(
        [method],
        presets,
        runs=runs,
        config=NavConfig(distance_m=distance, speed=speed, threshold=threshold, neighbours=neighbours),
        seed=seed,
        out=out,
        sensor_noise=sensor_noise,
        workers=workers,
        rrd=rrd,
    )
    say((out / "table.md").read_text())
    if rrd is not None:
        say(f"wrote {rrd}; open it with 'rerun {rrd}'")
    say(f"wrote {out / 'table.md'}, {out / 'table.csv'} and {out / 'runs'}/*.png")


def register(app: typer.Typer) -> None:
    """Add ``train cpn`` and ``eval nav`` to `app`."""
    add_command(app, "train cpn", cpn)
    add_command(app, "eval nav", nav)
