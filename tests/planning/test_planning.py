from __future__ import annotations

import numpy as np
import pytest
import torch

from depthkit.models.cpn import CPN, cpn_loss
from depthkit.planning.planner import Planner, PlannerConfig, cpn_scorer, select, uac_scores
from depthkit.planning.unscented import default_covariance, sigma_points


def test_cpn_shapes_and_loss_by_hand() -> None:
    torch.manual_seed(0)
    model = CPN()
    logits = model(torch.randn(5, 128), torch.randn(5, 6), torch.randn(5, 15, 4))
    assert logits.shape == (5, 15)
    x = torch.tensor([[0.0, 2.0]])
    y = torch.tensor([[1.0, 0.0]])
    expected = -(np.log(0.5) + np.log(1 - 1 / (1 + np.exp(-2.0)))) / 2
    assert float(cpn_loss(x, y)) == pytest.approx(expected, rel=1e-6)


def test_sigma_points_by_hand_and_moments_recovered() -> None:
    mu = np.array([1.0, 0.0, -0.5, 0.1, 0.0, 0.05])
    cov = default_covariance(0.2)
    sp = sigma_points(mu, cov, alpha=1.0, beta=2.0, kappa=0.0)
    assert sp.points.shape == (13, 6)
    # n = 6, λ = 0: W^m_0 = 0, W^c_0 = 2, others 1/12; spread ±sqrt(6)·0.2 on the velocity axes
    assert sp.wm[0] == 0.0 and sp.wc[0] == pytest.approx(2.0) and sp.wm[1:] == pytest.approx(1 / 12)
    np.testing.assert_allclose(sp.points[1, :3], mu[:3] + np.array([np.sqrt(6) * 0.2, 0, 0]), atol=1e-12)
    np.testing.assert_allclose(sp.points[7, :3], mu[:3] - [np.sqrt(6) * 0.2, 0, 0], atol=1e-12)
    assert (sp.points[:, 3:] == mu[3:]).all()
    np.testing.assert_allclose(sp.mean(sp.points), mu, atol=1e-12)
    d = sp.points - mu
    np.testing.assert_allclose(np.einsum("i,ij,ik->jk", sp.wc, d, d), cov, atol=1e-12)  # χ_0 - μ = 0
    full = np.cov(np.random.default_rng(0).normal(size=(6, 50)))
    sp2 = sigma_points(mu, full, alpha=0.5, beta=2.0, kappa=1.0)
    d2 = sp2.points - sp2.mean(sp2.points)
    np.testing.assert_allclose(np.einsum("i,ij,ik->jk", sp2.wm, d2, d2), full, atol=1e-10)


def test_uac_score_and_selection_on_constructed_scores() -> None:
    wm = np.array([0.5, 0.25, 0.25])
    wc = np.array([0.5, 0.25, 0.25])
    probs = np.zeros((3, 2, 2))
    probs[:, 0] = [[0.1, 0.2], [0.3, 0.2], [0.1, 0.0]]
    probs[:, 1] = 0.05
    e = np.exp(-0.04 * np.array([1, 2]))
    s0 = probs[:, 0] @ e
    mu0 = wm @ s0
    var0 = wc @ (s0 - mu0) ** 2
    out = uac_scores(probs, wm, wc, 0.04, 0.05)
    assert out[0] == pytest.approx(mu0 + 0.05 * np.sqrt(var0))
    assert out[1] == pytest.approx(0.05 * e.sum())
    yaw = np.array([0.5, 0.0, 0.0, -0.3])
    elev = np.array([0.0, 0.2, 0.0, 0.0])
    uac = np.array([0.0, 0.1, 0.1, 0.5])
    assert select(uac, yaw, elev, goal_yaw=0.0, goal_elevation=0.0, threshold=0.15) == 2  # straight at the goal
    assert select(uac, yaw, elev, goal_yaw=0.0, goal_elevation=0.0, threshold=0.05) == 0  # only the safest
    assert select(uac, yaw, elev, goal_yaw=0.0, goal_elevation=0.25, threshold=0.15) == 1  # goal above: climb
    # nothing under the threshold: the sequences within the margin of the lowest are safe
    assert select(uac + 1.0, yaw, elev, goal_yaw=0.0, goal_elevation=0.0, threshold=0.5, margin=0.15) == 2
    # an absolute threshold keeps level flight when climbing only looks a little safer
    level_vs_up = np.array([0.2, 0.05])
    assert select(level_vs_up, np.zeros(2), np.array([0.0, 0.3]), 0.0, 0.0, threshold=0.5, margin=0.1) == 0


def test_planner_avoids_the_blocked_side_and_turns_in_a_dead_end() -> None:
    cfg = PlannerConfig()
    _yaw, _ = cfg.library.angles()

    def blocked_ahead(states, seqs):  # collision certain for primitives within ±15° of straight ahead
        p = np.where(np.abs(seqs[:, 0, 3]) < np.radians(15), 0.9, 0.01)
        return np.broadcast_to(p[None, :, None], (len(states), len(seqs), seqs.shape[1])).copy()

    planner = Planner(blocked_ahead, cfg)
    d = planner.decide(np.zeros(6), goal_direction=np.array([1.0, 0.0, 0.0]), yaw=0.0)
    assert not d.dead_end and abs(d.action[3]) >= np.radians(15) and abs(d.action[3]) < np.radians(20)
    everything = Planner(lambda s, q: np.full((len(s), len(q), q.shape[1]), 0.9), cfg)
    d = everything.decide(np.zeros(6), goal_direction=np.array([0.0, -1.0, 0.0]), yaw=0.0)
    assert d.dead_end and d.index == -1 and d.action[:3].tolist() == [0, 0, 0] and d.action[3] < 0


def test_cpn_scorer_is_one_batch_matching_per_sequence_calls() -> None:
    torch.manual_seed(1)
    model = CPN().eval()
    latent = torch.randn(128)
    states = np.random.default_rng(0).normal(size=(13, 6)).astype(np.float32)
    seqs = PlannerConfig().library.sequences(1.0, 15)
    probs = cpn_scorer(model, latent)(states, seqs)
    assert probs.shape == (13, 256, 15)
    with torch.no_grad():
        direct = torch.sigmoid(model(latent[None], torch.from_numpy(states[4:5]), torch.from_numpy(seqs[100:101])))
    np.testing.assert_allclose(probs[4, 100], direct[0].numpy(), atol=1e-5)


def test_neighbours_keep_the_choice_away_from_the_edge_of_the_safe_set() -> None:
    from depthkit.planning.planner import erode_yaw

    safe = np.array([[1, 1, 0, 1, 1, 1, 1], [0, 1, 1, 1, 1, 1, 0]], bool).ravel()
    np.testing.assert_array_equal(erode_yaw(safe, 7, 0), safe)
    want = np.array(
        [[1, 0, 0, 0, 1, 1, 1], [0, 0, 1, 1, 1, 0, 0]], bool
    ).ravel()  # the edges of the library count as safe
    np.testing.assert_array_equal(erode_yaw(safe, 7, 1), want)
    # one row of 7 yaw angles, an obstacle at index 2: straight ahead (3) is safe but next to it
    yaw = np.linspace(-0.6, 0.6, 7)
    uac = np.where(np.arange(7) == 2, 5.0, 0.0)
    assert select(uac, yaw, np.zeros(7), 0.0, 0.0, threshold=0.5) == 3
    assert select(uac, yaw, np.zeros(7), 0.0, 0.0, threshold=0.5, neighbours=1, n_yaw=7) == 4
    # nothing survives the margin: the plain safe set is used
    blocked = np.array([0.0, 5.0, 0.0, 5.0, 0.0, 5.0, 0.0])
    assert select(blocked, yaw, np.zeros(7), 0.0, 0.0, threshold=0.5, neighbours=1, n_yaw=7) in (2, 4)


@pytest.mark.parametrize("pitch", [0.2, -0.15])
def test_goal_alignment_uses_the_flown_elevation_when_pitched(pitch: float) -> None:
    """Every primitive safe, a level goal: the planner flies level, whatever the camera's pitch."""
    cfg = PlannerConfig()
    planner = Planner(lambda s, q: np.zeros((len(s), len(q), q.shape[1])), cfg)
    state = np.array([0.0, 0.0, 0.0, 0.0, 0.0, pitch])
    d = planner.decide(state, goal_direction=np.array([1.0, 0.0, 0.0]), yaw=0.0)
    assert not d.dead_end
    flown = np.degrees(np.arcsin(d.action[2] / np.linalg.norm(d.action[:3])))
    assert abs(flown) < 1e-6 and abs(d.action[3]) < np.radians(2)
    # the same with the plain grid: the flown elevation nearest the goal's, not the camera-relative one
    plain = Planner(planner.scorer, PlannerConfig(library=type(cfg.library)(level_row=False)))
    d = plain.decide(state, goal_direction=np.array([1.0, 0.0, 0.0]), yaw=0.0)
    flown = np.degrees(np.arcsin(d.action[2] / np.linalg.norm(d.action[:3])))
    _, elev = plain.config.library.angles(pitch)
    assert abs(flown) == pytest.approx(np.degrees(np.abs(elev).min()), abs=1e-3)
    assert abs(flown) < 3.0
