"""The success-rate interval printed beside every Table II cell, and what a flight feeds its models."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from depthkit.navigation.evaluate import summarize, wilson_interval


@pytest.mark.parametrize(
    ("successes", "runs", "low", "high"),
    [(20, 20, 83.89, 100.0), (10, 20, 29.93, 70.07), (0, 20, 0.0, 16.11), (19, 20, 76.39, 99.11)],
)
def test_wilson_interval_matches_published_values(successes: int, runs: int, low: float, high: float) -> None:
    lo, hi = wilson_interval(successes, runs)
    assert lo == pytest.approx(low, abs=0.01) and hi == pytest.approx(high, abs=0.01)


def test_interval_narrows_with_runs_and_holds_the_rate() -> None:
    a, b = wilson_interval(6, 8), wilson_interval(15, 20)
    assert b[1] - b[0] < a[1] - a[0]
    assert b[0] < 75.0 < b[1]


def test_summarize_carries_the_interval() -> None:
    rows = [
        {
            "preset": "dense",
            "method": "m",
            "success": i < 12,
            "collision_section": None,
            "outcome": "success",
            "mean_speed": 1.0,
            "path_length_m": 150.0,
            "decisions_per_s": 10.0,
        }
        for i in range(20)
    ]
    (entry,) = summarize(rows, ["m"], ["dense"])
    assert entry["success_pct"] == 60.0
    assert (entry["success_ci95_low"], entry["success_ci95_high"]) == pytest.approx(wilson_interval(12, 20))


def _flight_models(tmp_path: Path, latent_precision: str | None) -> tuple[Path, Path]:
    from depthkit.models.checkpoint import save_checkpoint
    from depthkit.models.cpn import CPN, CPNConfig
    from depthkit.models.sevae import SeVAE, SeVAEModelConfig

    torch.manual_seed(0)
    vae = save_checkpoint(
        tmp_path / "vae.pt",
        {"model_config": SeVAEModelConfig("135x240").to_dict(), "model": SeVAE(135, 240).state_dict()},
    )
    state = {"model_config": CPNConfig().to_dict(), "model": CPN(CPNConfig()).state_dict(), "input_size": None}
    if latent_precision is not None:
        state["latent_precision"] = latent_precision
    return vae, save_checkpoint(tmp_path / "cpn.pt", state, kind="cpn")


@pytest.mark.parametrize(("recorded", "flown", "encoded"), [(None, "bf16", "fp32"), ("bf16", "fp32", "bf16")])
def test_flights_encode_at_the_precision_of_the_training_latents(
    tmp_path: Path, recorded: str | None, flown: str, encoded: str
) -> None:
    """The encoder runs as the CPN's latents were made (fp32 where the checkpoint does not
    say), whatever precision the CPN flies at."""
    from depthkit.models.input import depth_to_input
    from depthkit.models.load import load_cpn, load_model
    from depthkit.models.precision import autocast, channels_last, to_layout
    from depthkit.navigation.evaluate import Method, learned_scorer_factory
    from depthkit.planning.planner import cpn_scorer

    vae, cpn_path = _flight_models(tmp_path, recorded)
    depth = np.random.default_rng(0).uniform(0.5, 9.0, (135, 240)).astype(np.float32)
    states = np.random.default_rng(1).normal(size=(2, 6)).astype(np.float32)
    seqs = np.random.default_rng(2).normal(size=(3, 15, 4)).astype(np.float32)
    make = learned_scorer_factory(Method("m", str(cpn_path), str(vae), flown), 10.0, False, 100.0)
    flown_scores = make(lambda: (np.zeros(6), 0.0), depth)(states, seqs)
    encoder, _ = load_model(vae)
    channels_last(encoder)
    cpn, _ = load_cpn(cpn_path)
    channels_last(cpn)
    x = to_layout(depth_to_input(depth, depth > 0, depth_unit_m=1.0, max_depth_m=10.0, size=(135, 240)))

    def scores_encoded_at(precision: str) -> np.ndarray:
        with torch.no_grad(), autocast(precision):
            latent = encoder.encode(x)[0].float()
        return cpn_scorer(cpn, latent, flown)(states, seqs)

    other = "bf16" if encoded == "fp32" else "fp32"
    np.testing.assert_array_equal(flown_scores, scores_encoded_at(encoded))  # the same computation, bit for bit
    assert not np.array_equal(flown_scores, scores_encoded_at(other))


def test_the_noisy_flight_camera_drops_thin_pixels_as_the_sim_ingester_does() -> None:
    """``eval nav --sensor-noise`` flies through the sim's sensor model, thin-obstacle dropouts
    included (the flight camera knows the world's thin instances), invalid pixels 0."""
    from depthkit.navigation.evaluate import sensor_camera
    from depthkit.sim.render import Renderer
    from depthkit.sim.shapes import Box
    from depthkit.sim.world import World, WorldConfig, WorldObject
    from depthkit.vehicle.camera import camera_intrinsics

    eye = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    rod = WorldObject(1, "rod", 0.03, True, (Box((8.0, 0.0, 3.0), eye, (0.15, 0.15, 3.0)),))
    wall = WorldObject(2, "wall", 0.3, False, (Box((9.5, 0.0, 3.0), eye, (0.15, 20.0, 3.0)),))
    world = World("rod", WorldConfig(), (rod, wall), ((-5.0, -20.0, 0.0), (40.0, 20.0, 6.0)))
    intr = camera_intrinsics(128, 72)
    renderer = Renderer(128, 72, intr, 10.0)
    try:
        pose = np.eye(4)
        pose[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # camera looking along +x
        pose[:3, 3] = (0.0, 0.0, 1.5)
        clean, ids = renderer.render(world, pose)
        camera = sensor_camera(lambda p: renderer.render(world, p), world, intr.fx, 10.0, np.random.default_rng(0))
        noisy, noisy_ids = camera(pose)
        again, _ = sensor_camera(lambda p: renderer.render(world, p), world, intr.fx, 10.0, np.random.default_rng(0))(
            pose
        )
    finally:
        renderer.close()
    on_rod = (ids == 1) & (clean > 0)
    assert on_rod.sum() > 20 and np.array_equal(noisy_ids, ids)
    dropped = on_rod & (noisy == 0)
    assert 0 < dropped.sum() < on_rod.sum()  # about half the rod at 8 m, not all of it
    kept = (ids == 2) & (noisy > 0)
    assert kept.sum() > 0.5 * (ids == 2).sum() and not np.array_equal(noisy[kept], clean[kept])  # depth noise
    np.testing.assert_array_equal(noisy, again)  # seeded
