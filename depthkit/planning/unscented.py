"""Sigma points of the unscented transform for the robot's partial state.

N_Σ = 2n + 1 points for an n-dimensional state (n = γ = 6 here), with the scaled UT:
λ = α²(n + κ) − n; χ_0 = μ, χ_{i} = μ + [√((n+λ)Σ)]_i, χ_{n+i} = μ − [√((n+λ)Σ)]_i;
W^m_0 = λ/(n+λ), W^c_0 = W^m_0 + 1 − α² + β, W^m_i = W^c_i = 1/(2(n+λ)). The matrix root is
the symmetric one (eigen-decomposition), so a Σ with zero variances (ω_z, roll, pitch by
default) is fine.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SigmaPoints", "default_covariance", "sigma_points"]


@dataclass(frozen=True)
class SigmaPoints:
    points: np.ndarray  # (2n+1, n)
    wm: np.ndarray  # (2n+1,)
    wc: np.ndarray  # (2n+1,)

    def mean(self, values: np.ndarray) -> np.ndarray:
        """UT mean of values (2n+1, ...) computed at the points."""
        return np.tensordot(self.wm, values, axes=1)

    def variance(self, values: np.ndarray) -> np.ndarray:
        mu = self.mean(values)
        return np.tensordot(self.wc, (values - mu) ** 2, axes=1)


def default_covariance(sigma_v: float = 0.2) -> np.ndarray:
    """Σ_t = diag(σ_v², σ_v², σ_v², 0, 0, 0): velocity uncertainty only (σ_v = 0.2 m/s)."""
    return np.diag([sigma_v**2] * 3 + [0.0] * 3)


def sigma_points(
    mean: np.ndarray, cov: np.ndarray, alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0
) -> SigmaPoints:
    mu = np.asarray(mean, np.float64)
    n = mu.size
    lam = alpha**2 * (n + kappa) - n
    if n + lam <= 0:
        raise ValueError(f"UT parameters give n + λ = {n + lam} <= 0")
    w, v = np.linalg.eigh((np.asarray(cov, np.float64) + np.asarray(cov, np.float64).T) / 2)
    root = (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T * np.sqrt(n + lam)
    pts = np.concatenate([mu[None], mu + root.T, mu - root.T])
    wm = np.full(2 * n + 1, 1.0 / (2 * (n + lam)))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = wm[0] + 1 - alpha**2 + beta
    return SigmaPoints(pts, wm, wc)
