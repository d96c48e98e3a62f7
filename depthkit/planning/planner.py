"""From CPN scores under state uncertainty to the action to fly.

One batched forward pass per decision scores every primitive of the library at every sigma
point (256 x 13 = 3,328 sequences). Per sequence and sigma point the score is
s = Σ_{t=1..T} e^(−0.04 t) ĉ_t; its UT mean μ and variance σ² give ĉ^uac = μ + kσ. As in
the paper, the safe set is found by thresholding ĉ^uac (at most `threshold`; when nothing
is that safe, the sequences within `margin` of the lowest), and among the safe sequences
the one whose velocity is best aligned with the goal direction (largest cosine, in 3-D) is
chosen; its first action is flown (receding horizon). The planner takes the most
goal-aligned of the safe sequences, so it sits on the edge of the safe set, where a
network's errors cost most: with ``neighbours = n`` a primitive counts as safe only when the
n primitives on either side of it in yaw are safe too (a margin around obstacles; when that
leaves nothing, the plain safe set is used). An absolute threshold matters: the
collision data make climbing look a little safer than level flight everywhere (the ground
is below, the sky is empty), and a set relative to the lowest score would keep only the
climbing primitives. When even the best sequence scores above `dead_end` times the
largest possible score (Σ_t e^(−0.04 t), every step certain to collide), the robot stops
and turns in place toward the goal.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from depthkit.models.precision import autocast
from depthkit.planning.unscented import default_covariance, sigma_points
from depthkit.vehicle.primitives import PrimitiveLibrary

__all__ = ["Decision", "Planner", "PlannerConfig", "cpn_scorer", "erode_yaw", "select", "uac_scores"]

# scorer(states (S, 6), sequences (N, T, 4)) -> collision probabilities (S, N, T)
Scorer = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class PlannerConfig:
    speed: float = 1.0
    horizon: int = 15
    decay: float = 0.04
    k: float = 0.05
    threshold: float = 0.5  # safe: ĉ^uac at most this (about one certain collision late in the horizon)
    margin: float = 0.15  # when nothing is safe: within this of the lowest ĉ^uac
    neighbours: int = 0  # yaw neighbours on each side that must be safe too
    dead_end: float = 0.5  # fraction of the largest possible score
    turn_in_place: float = np.radians(30.0)
    sigma_v: float = 0.2
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0
    library: PrimitiveLibrary = field(default_factory=PrimitiveLibrary)


@dataclass(frozen=True)
class Decision:
    action: np.ndarray  # (4,) the first action of the chosen sequence
    index: int  # chosen primitive, -1 when turning in place
    uac: np.ndarray  # (N,) ĉ^uac of every primitive
    dead_end: bool


def uac_scores(probs: np.ndarray, wm: np.ndarray, wc: np.ndarray, decay: float, k: float) -> np.ndarray:
    """ĉ^uac (N,) from probabilities (S, N, T) at S sigma points with UT weights."""
    t = np.arange(1, probs.shape[-1] + 1)
    s = (probs * np.exp(-decay * t)).sum(axis=-1)  # (S, N)
    mu = np.tensordot(wm, s, axes=1)
    var = np.tensordot(wc, (s - mu) ** 2, axes=1)
    return np.asarray(mu + k * np.sqrt(np.clip(var, 0.0, None)))


def _angle(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def erode_yaw(safe: np.ndarray, n_yaw: int, neighbours: int) -> np.ndarray:
    """`safe` (elevation-major, `n_yaw` per row) where the `neighbours` on either side are safe too.

    Beyond the library's edges nothing is known, so those do not count against a primitive.
    """
    if neighbours <= 0:
        return safe
    grid = np.pad(safe.reshape(-1, n_yaw), ((0, 0), (neighbours, neighbours)), constant_values=True)
    out = np.ones((grid.shape[0], n_yaw), bool)
    for d in range(2 * neighbours + 1):
        out &= grid[:, d : d + n_yaw]
    return out.ravel()


def select(
    uac: np.ndarray,
    yaw: np.ndarray,
    elevation: np.ndarray,
    goal_yaw: float,
    goal_elevation: float,
    threshold: float,
    margin: float = 0.0,
    neighbours: int = 0,
    n_yaw: int = 1,
) -> int:
    """Index of the safe sequence whose direction is closest to the goal's (lowest ĉ^uac on ties).

    Safe: ĉ^uac at most `threshold` (and, with `neighbours`, so are that many yaw neighbours
    on each side in rows of `n_yaw`), or, when none is, within `margin` of the lowest.
    Directions are (yaw, elevation) in the vehicle frame.
    """
    below = uac <= threshold
    safe = np.flatnonzero(erode_yaw(below, n_yaw, neighbours))
    if not safe.size:
        safe = np.flatnonzero(below)
    if not safe.size:
        safe = np.flatnonzero(uac <= uac.min() + margin)
    cos = np.cos(elevation[safe]) * np.cos(goal_elevation) * np.cos(yaw[safe] - goal_yaw) + np.sin(
        elevation[safe]
    ) * np.sin(goal_elevation)
    return int(safe[np.lexsort((uac[safe], -cos.round(9)))[0]])


class Planner:
    """Chooses actions from a scorer: the CPN (`cpn_scorer`) or any function of that shape."""

    def __init__(self, scorer: Scorer, config: PlannerConfig | None = None) -> None:
        self.scorer = scorer
        self.config = config or PlannerConfig()

    def decide(
        self, state: np.ndarray, goal_direction: np.ndarray, yaw: float, covariance: np.ndarray | None = None
    ) -> Decision:
        """`state` is the partial state s_t; `goal_direction` a world-frame vector; `yaw` the heading."""
        c = self.config
        cov = default_covariance(c.sigma_v) if covariance is None else covariance
        sp = sigma_points(state, cov, c.alpha, c.beta, c.kappa)
        pitch = float(state[5])
        seqs = c.library.sequences(c.speed, c.horizon, pitch)
        probs = self.scorer(sp.points.astype(np.float32), seqs)
        uac = uac_scores(probs, sp.wm, sp.wc, c.decay, c.k)
        g = np.asarray(goal_direction, np.float64)
        goal_yaw = float(_angle(np.arctan2(g[1], g[0]) - yaw))
        goal_elev = float(np.arctan2(g[2], np.hypot(g[0], g[1])))
        worst = float(np.exp(-c.decay * np.arange(1, c.horizon + 1)).sum())
        if uac.min() > c.dead_end * worst:
            turn = c.turn_in_place if goal_yaw >= 0 else -c.turn_in_place
            return Decision(np.array([0.0, 0.0, 0.0, turn], np.float32), -1, uac, True)
        # `angles(pitch)` gives the flown elevation (camera-relative less the pitch): the goal is
        # compared with the direction the primitive flies, as the paper's alignment term does
        prim_yaw, prim_elev = c.library.angles(pitch)
        idx = select(
            uac, prim_yaw, prim_elev, goal_yaw, goal_elev, c.threshold, c.margin, c.neighbours, c.library.n_yaw
        )
        return Decision(seqs[idx, 0].copy(), idx, uac, False)


def cpn_scorer(model: torch.nn.Module, latent: torch.Tensor, precision: str = "fp32") -> Scorer:
    """A scorer running the CPN once for all sigma points x sequences (one batched pass),
    under bf16 autocast when `precision` (resolved, `depthkit.models.precision`) is bf16."""

    @torch.no_grad()
    def score(states: np.ndarray, seqs: np.ndarray) -> np.ndarray:
        with autocast(precision):
            return _score(states, seqs)

    def _score(states: np.ndarray, seqs: np.ndarray) -> np.ndarray:
        n_s, n_q = len(states), len(seqs)
        s = torch.from_numpy(states).float()
        h0, c0 = model.initial_state(latent.reshape(1, -1).expand(n_s, -1), s)  # type: ignore[operator]
        a = torch.from_numpy(seqs).float()
        h = h0[:, None].expand(n_s, n_q, -1).reshape(n_s * n_q, -1)
        c = c0[:, None].expand(n_s, n_q, -1).reshape(n_s * n_q, -1)
        acts = a[None].expand(n_s, -1, -1, -1).reshape(n_s * n_q, *a.shape[1:])
        logits = model.rollout(h.contiguous(), c.contiguous(), acts)  # type: ignore[operator]
        return torch.sigmoid(logits.float()).reshape(n_s, n_q, -1).numpy()

    return score
