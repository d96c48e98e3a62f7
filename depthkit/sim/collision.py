"""A world as a collision model: exact signed distance to the union of its primitives.

Primitives of one kind are stacked into arrays so that distances to all of them come from
a few vectorised numpy expressions; points are processed in chunks to bound memory. Collision
checks only need to know whether a point is within a small distance of something, so
`query(points, limit=)` first drops every primitive whose bounding sphere lies farther than
`limit` from the points' bounding box: in a 150 m world only the few nearby obstacles remain.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from depthkit.sim.shapes import Box, Convex, Cylinder, HalfSpace, Shape, Sphere

__all__ = ["CollisionModel"]


class CollisionModel:
    """Signed distance (metres, negative inside) and the nearest instance, for many points."""

    def __init__(self, shapes: Sequence[Shape], instances: Sequence[int], chunk: int = 512) -> None:
        self.chunk = chunk
        boxes: list[tuple[Box, int]] = []
        cyls: list[tuple[Cylinder, int]] = []
        sph: list[tuple[Sphere, int]] = []
        hs: list[tuple[HalfSpace, int]] = []
        self._convex: list[tuple[Convex, int]] = []
        for s, i in zip(shapes, instances, strict=True):
            if isinstance(s, Box):
                boxes.append((s, i))
            elif isinstance(s, Cylinder):
                cyls.append((s, i))
            elif isinstance(s, Sphere):
                sph.append((s, i))
            elif isinstance(s, HalfSpace):
                hs.append((s, i))
            elif isinstance(s, Convex):
                self._convex.append((s, i))
            else:
                raise TypeError(f"no signed distance for {type(s).__name__}")
        self._box_c = np.array([b.center for b, _ in boxes], dtype=np.float64).reshape(-1, 3)
        self._box_r = np.array([b.rotation for b, _ in boxes], dtype=np.float64).reshape(-1, 3, 3)
        self._box_h = np.array([b.half for b, _ in boxes], dtype=np.float64).reshape(-1, 3)
        self._box_i = np.array([i for _, i in boxes], dtype=np.int64)
        a = np.array([c.a for c, _ in cyls], dtype=np.float64).reshape(-1, 3)
        b = np.array([c.b for c, _ in cyls], dtype=np.float64).reshape(-1, 3)
        self._cyl_a = a
        self._cyl_len = np.linalg.norm(b - a, axis=1)
        self._cyl_axis = (b - a) / np.maximum(self._cyl_len, 1e-12)[:, None]
        self._cyl_r = np.array([c.radius for c, _ in cyls], dtype=np.float64)
        self._cyl_i = np.array([i for _, i in cyls], dtype=np.int64)
        self._sph_c = np.array([s.center for s, _ in sph], dtype=np.float64).reshape(-1, 3)
        self._sph_r = np.array([s.radius for s, _ in sph], dtype=np.float64)
        self._sph_i = np.array([i for _, i in sph], dtype=np.int64)
        self._hs_n = np.array([h.normal for h, _ in hs], dtype=np.float64).reshape(-1, 3)
        self._hs_d = np.array([h.offset for h, _ in hs], dtype=np.float64)
        self._hs_i = np.array([i for _, i in hs], dtype=np.int64)
        self._convex_spheres = [c.bounding_sphere() for c, _ in self._convex]
        # bounding spheres per kind, for culling (half-spaces are never culled)
        self._bounds = {
            "box": (self._box_c, np.linalg.norm(self._box_h, axis=1)),
            "cyl": (self._cyl_a + 0.5 * self._cyl_len[:, None] * self._cyl_axis, 0.5 * self._cyl_len + self._cyl_r),
            "sph": (self._sph_c, self._sph_r),
        }

    _KIND_ARRAYS: ClassVar[dict[str, tuple[str, ...]]] = {
        "box": ("_box_c", "_box_r", "_box_h", "_box_i"),
        "cyl": ("_cyl_a", "_cyl_len", "_cyl_axis", "_cyl_r", "_cyl_i"),
        "sph": ("_sph_c", "_sph_r", "_sph_i"),
    }

    def _near(self, lo: np.ndarray, hi: np.ndarray) -> CollisionModel:
        """The model restricted to primitives whose bounding sphere meets the box [lo, hi]."""
        sub = object.__new__(CollisionModel)
        sub.__dict__.update(self.__dict__)
        for kind, names in self._KIND_ARRAYS.items():
            c, r = self._bounds[kind]
            keep = np.linalg.norm(c - np.clip(c, lo, hi), axis=1) <= r
            for name in names:
                setattr(sub, name, getattr(self, name)[keep])
        near = [k for k, (c, r) in enumerate(self._convex_spheres) if np.linalg.norm(c - np.clip(c, lo, hi)) <= r]
        sub._convex = [self._convex[k] for k in near]
        sub._convex_spheres = [self._convex_spheres[k] for k in near]
        return sub

    def signed_distance(self, points: np.ndarray, limit: float | None = None) -> np.ndarray:
        return self.query(points, limit)[0]

    def query(self, points: np.ndarray, limit: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(signed distance (n,), nearest instance id (n,), 0 where the world is empty).

        With `limit`, distances are exact up to `limit` and at least `limit` beyond it (the
        nearest instance is then only known within `limit`).
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        dist = np.full(len(p), np.inf)
        ids = np.zeros(len(p), dtype=np.int64)
        model = self
        if limit is not None and len(p):
            model = self._near(p.min(axis=0) - limit, p.max(axis=0) + limit)
        for s in range(0, len(p), self.chunk):
            d, i = model._query_chunk(p[s : s + self.chunk])
            dist[s : s + len(d)], ids[s : s + len(d)] = d, i
        return dist, ids

    def _query_chunk(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        best = np.full(len(p), np.inf)
        ids = np.zeros(len(p), dtype=np.int64)

        def take(d: np.ndarray, inst: np.ndarray) -> None:
            if d.shape[1] == 0:
                return
            j = np.argmin(d, axis=1)
            dj = d[np.arange(len(p)), j]
            better = dj < best
            best[better] = dj[better]
            ids[better] = inst[j[better]]

        if len(self._box_c):
            local = np.einsum("pbi,bij->pbj", p[:, None, :] - self._box_c[None], self._box_r)
            q = np.abs(local) - self._box_h[None]
            d = np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)
            take(d, self._box_i)
        if len(self._cyl_a):
            pa = p[:, None, :] - self._cyl_a[None]
            along = np.einsum("pci,ci->pc", pa, self._cyl_axis)
            radial = np.linalg.norm(pa - along[..., None] * self._cyl_axis[None], axis=-1) - self._cyl_r
            half = 0.5 * self._cyl_len
            axial = np.abs(along - half) - half
            d = np.hypot(np.maximum(radial, 0.0), np.maximum(axial, 0.0)) + np.minimum(np.maximum(radial, axial), 0.0)
            take(d, self._cyl_i)
        if len(self._sph_c):
            d = np.linalg.norm(p[:, None, :] - self._sph_c[None], axis=-1) - self._sph_r
            take(d, self._sph_i)
        if len(self._hs_n):
            take(p @ self._hs_n.T - self._hs_d, self._hs_i)
        for (shape, inst), (c, r) in zip(self._convex, self._convex_spheres, strict=True):
            near = np.flatnonzero(np.linalg.norm(p - c, axis=1) - r < best)
            if near.size:
                d = shape.signed_distance(p[near])
                better = d < best[near]
                best[near[better]] = d[better]
                ids[near[better]] = inst
        return best, ids
