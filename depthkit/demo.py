"""The built-in demo: the whole pipeline on data it makes itself, in a few minutes on a CPU.

A RealSense-style recording and an NYU-format file are written, then ingested with
simulated worlds into one store; thin obstacles are labeled, a split made and exported; a
seVAE and its vanilla twin are trained briefly and compared with the FFT baseline; collision
episodes are flown (by the planner with the geometry oracle, random primitives mixed in, and
counterfactual alternatives at every step), a CPN trained on them, and one closed-loop
flight made with it. Every
step writes what a person would look at.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

__all__ = ["DemoSize", "run_demo"]

NAV_SPEED = 1.5  # m/s: the speed episodes are collected at and the flight is flown at


@dataclass(frozen=True)
class DemoSize:
    """How much the demo does; the defaults run in a few minutes on two cores."""

    recording_frames: int = 30
    nyu_frames: int = 8
    sim_worlds: int = 2
    sim_frames: int = 48
    sevae_epochs: int = 6
    sevae_lr: float = 1e-3
    sevae_size: str = "135x240"
    episodes: int = 6
    episode_timeout_s: float = 12.0
    cpn_epochs: int = 15
    nav_distance_m: float = 25.0


def run_demo(out_dir: str | Path, say: Callable[[str], None] = print, size: DemoSize | None = None) -> dict[str, Path]:
    """Run every stage into `out_dir`; returns the paths of what was made."""
    from depthkit.data import export_split, make_split, split_table
    from depthkit.episodes.build import build_datapoints, episode_stats
    from depthkit.episodes.collect import CollectConfig, collect_episodes
    from depthkit.episodes.plot import plot_episode
    from depthkit.eval import evaluate_recon
    from depthkit.ingest.nyu import ingest_nyu
    from depthkit.ingest.ros import ingest_many
    from depthkit.ingest.sim import ingest_sim
    from depthkit.label.auto import label_auto, propose
    from depthkit.navigation.evaluate import Method, evaluate_nav
    from depthkit.navigation.policy import PolicyConfig, make_planner_policy
    from depthkit.navigation.run import NavConfig
    from depthkit.preview import preview
    from depthkit.samples.nyu import write_demo_mat
    from depthkit.samples.ros import write_demo_recording
    from depthkit.store import create_store
    from depthkit.store.summary import summarize
    from depthkit.train import SeVAEConfig, train_sevae
    from depthkit.train.cpn import CPNTrainConfig, train_cpn

    n = size or DemoSize()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    made: dict[str, Path] = {}
    store_path = out / "store.zarr"
    store = create_store(store_path, exist_ok=True)

    say("1/7 ingest: a RealSense recording, an NYU Depth v2 file, simulated worlds")
    (out / "recordings").mkdir(exist_ok=True)
    bag = out / "recordings" / "demo_d435.bag"
    if not bag.exists():  # the demo can run again over its own folder
        write_demo_recording(bag, n_frames=n.recording_frames)
    ingest_many(store, [bag], say=say)
    mat = out / "recordings" / "nyu_demo.mat"
    if not mat.exists():
        write_demo_mat(mat, n_frames=n.nyu_frames)
    ingest_nyu(store, mat)
    ingest_sim(store, preset="dense", worlds=n.sim_worlds, frames_per_world=n.sim_frames, sensor_noise=True)

    say("2/7 label: thin flags from measured widths, proposals for the real recording")
    label_auto(store)
    propose(store)
    made["preview"] = preview(store, out / "preview.png", n=12)
    summary = summarize(store)
    say(
        f"    {summary['frames']} frames in {summary['shards']} shards, {summary['labeled_frames']} labeled; "
        f"picture: {made['preview']}"
    )

    say("3/7 split and export")
    split = make_split(store, val=0.25, replace=True)  # the demo can run again over its own folder
    for row in split_table(store, split):
        say(f"    {row['kind']:10s} train {row['train']:4d}  val {row['val']:4d}")
    made["export"] = export_split(store, out / "export" / "val.h5", side="val", overwrite=True)

    say("4/7 seVAE and vanilla VAE (a short run), compared with the FFT baseline")
    runs = {}
    for name, vanilla in (("sevae", False), ("vae", True)):
        run = out / "runs" / name
        cfg = SeVAEConfig(
            store=str(store_path),
            out=str(run),
            epochs=n.sevae_epochs,
            batch=16,
            lr=n.sevae_lr,
            size=n.sevae_size,
            vanilla=vanilla,
            workers=0,
            resume=(run / "last.pt").exists(),
        )
        runs[name] = train_sevae(cfg, say=lambda _m: None).checkpoint
    short_run = (
        f"The demo trains each model for {n.sevae_epochs} epoch{'s' if n.sevae_epochs != 1 else ''} only, "
        "so blurry reconstructions are expected. "
        f"Train longer for sharp ones: depthkit train sevae {store_path} --out runs/sevae --epochs 40"
    )
    recon = evaluate_recon(
        store_path,
        split="default",
        side="val",
        checkpoints=[runs["sevae"], runs["vae"]],
        fft=True,
        out=out / "recon",
        caption=short_run,
    )
    say(recon.markdown)
    say(f"    {short_run}")
    made["recon"] = out / "recon"

    say("5/7 collision episodes in a dense world")
    episodes = create_store(out / "episodes.zarr", exist_ok=True)
    policy = PolicyConfig(explore=0.3, speed=NAV_SPEED)
    collect_cfg = CollectConfig(
        preset="dense",
        episodes=n.episodes,
        episodes_per_world=n.episodes,
        timeout_s=n.episode_timeout_s,
        heading_deg=30.0,
        alternatives=4,
        policy=policy.describe(),
    )
    collect_episodes(episodes, collect_cfg, policy=make_planner_policy(policy, collect_cfg, episodes))
    build_datapoints(episodes, flip=True, balance_ratio=0.3)
    stats = episode_stats(episodes)
    say(f"    {stats['episodes']} episodes, {stats['steps']} steps, collision rate {stats['collision_rate']:.0%}")
    made["episode"] = plot_episode(episodes, out / "episode.png")

    say("6/7 CPN on the seVAE latents")
    cpn_dir = out / "runs" / "cpn"
    cpn_run = train_cpn(
        CPNTrainConfig(
            store=str(out / "episodes.zarr"),
            datapoints="default",
            vae=str(runs["sevae"]),
            out=str(cpn_dir),
            epochs=n.cpn_epochs,
            batch=32,
            lr=1e-3,
            resume=(cpn_dir / "last.pt").exists(),
        ),
        say=say,
    )
    made["cpn"] = cpn_run

    say("7/7 a closed-loop flight with seVAE + CPN")
    evaluate_nav(
        [Method("seVAE-CPN", str(cpn_run / "best.pt"), str(runs["sevae"]))],
        ["sparse"],
        runs=1,
        config=NavConfig(distance_m=n.nav_distance_m, speed=NAV_SPEED, threshold=0.15, neighbours=2),
        out=out / "nav",
    )
    made["nav"] = out / "nav"
    say((out / "nav" / "table.md").read_text().splitlines()[2])
    say("")
    say(f"results in {out}:")
    for key, path in made.items():
        say(f"  {key:8s} {path}")
    return made
