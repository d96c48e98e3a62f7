"""Poisson-disc sampling in a rectangle (Bridson's algorithm), seeded."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["poisson_disc"]


def poisson_disc(
    width: float, height: float, radius: float, rng: np.random.Generator, *, k: int = 30, max_points: int = 60000
) -> np.ndarray:
    """Points (n, 2) in [0, width) x [0, height), no two closer than `radius`."""
    if radius <= 0 or width <= 0 or height <= 0:
        raise ValueError("poisson_disc needs positive sizes and radius")
    cell = radius / math.sqrt(2.0)
    gw, gh = math.ceil(width / cell), math.ceil(height / cell)
    grid = -np.ones((gh, gw), dtype=np.int64)
    pts: list[tuple[float, float]] = []

    def fits(x: float, y: float) -> bool:
        gx, gy = int(x / cell), int(y / cell)
        ys, ye = max(gy - 2, 0), min(gy + 3, gh)
        xs, xe = max(gx - 2, 0), min(gx + 3, gw)
        for j in grid[ys:ye, xs:xe].ravel():
            if j >= 0:
                px, py = pts[j]
                if (px - x) ** 2 + (py - y) ** 2 < radius * radius:
                    return False
        return True

    def add(x: float, y: float) -> None:
        grid[int(y / cell), int(x / cell)] = len(pts)
        pts.append((x, y))
        active.append(len(pts) - 1)

    active: list[int] = []
    add(float(rng.uniform(0, width)), float(rng.uniform(0, height)))
    while active and len(pts) < max_points:
        i = int(rng.integers(len(active)))
        px, py = pts[active[i]]
        r = rng.uniform(radius, 2 * radius, size=k)
        a = rng.uniform(0, 2 * math.pi, size=k)
        cand = np.stack([px + r * np.cos(a), py + r * np.sin(a)], axis=1)
        placed = False
        for x, y in cand:
            if 0 <= x < width and 0 <= y < height and fits(float(x), float(y)):
                add(float(x), float(y))
                placed = True
                break
        if not placed:
            active[i] = active[-1]
            active.pop()
    return np.asarray(pts, dtype=np.float64).reshape(-1, 2)
