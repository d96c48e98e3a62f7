"""Test oracle: an exact analytic ray caster for the world primitives (no tessellation)."""

from __future__ import annotations

import numpy as np

from depthkit.geometry import Intrinsics
from depthkit.sim.shapes import Box, Convex, Cylinder, HalfSpace, Shape, Sphere
from depthkit.sim.world import World

__all__ = ["oracle_frame", "pixel_rays", "ray_cast"]

INF = np.inf


def pixel_rays(intr: Intrinsics, width: int, height: int) -> np.ndarray:
    """Unnormalised camera-frame directions (H*W, 3) with z = 1 through each pixel centre."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    d = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1)
    return d.reshape(-1, 3)


def _sphere(o: np.ndarray, d: np.ndarray, s: Sphere) -> np.ndarray:
    oc = o - np.asarray(s.center)
    a = (d * d).sum(1)
    b = d @ oc
    c = oc @ oc - s.radius**2
    disc = b * b - a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    t0, t1 = (-b - root) / a, (-b + root) / a
    t = np.where(t0 > 0, t0, np.where(t1 > 0, t1, INF))
    return np.where(disc >= 0, t, INF)


def _slabs(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1, t2 = (lo - o) * inv, (hi - o) * inv
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.where((tmax >= tmin) & (tmax > 0), np.where(tmin > 0, tmin, tmax), INF)


def _box(o: np.ndarray, d: np.ndarray, b: Box) -> np.ndarray:
    r = np.asarray(b.rotation)
    lo = (o - np.asarray(b.center)) @ r
    h = np.asarray(b.half)
    return _slabs(np.broadcast_to(lo, d.shape), d @ r, -h, h)


def _cylinder(o: np.ndarray, d: np.ndarray, c: Cylinder) -> np.ndarray:
    a, b = np.asarray(c.a), np.asarray(c.b)
    length = np.linalg.norm(b - a)
    w = (b - a) / length
    oa = o - a
    dw, ow = d @ w, oa @ w
    dp = d - dw[:, None] * w
    op = oa - ow * w
    qa = (dp * dp).sum(1)
    qb = dp @ op
    qc = op @ op - c.radius**2
    disc = qb * qb - qa * qc
    root = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-qb - root) / qa
    h = ow + t_side * dw
    side = np.where((disc >= 0) & (qa > 1e-15) & (t_side > 0) & (h >= 0) & (h <= length), t_side, INF)
    best = side
    for cap, normal in ((0.0, -1.0), (length, 1.0)):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (cap - ow) / dw
        p = op + t[:, None] * dp
        hit = (t > 0) & ((p * p).sum(1) <= c.radius**2) & (dw * normal < 0)
        best = np.minimum(best, np.where(hit, t, INF))
    return best


def _convex(o: np.ndarray, d: np.ndarray, c: Convex) -> np.ndarray:
    n, off = c.planes()
    num = off - n @ o  # inside: n.(o + t d) <= off
    den = d @ n.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / den
    enter = np.where(den < 0, t, -INF).max(1)
    leave = np.where(den > 0, t, INF).min(1)
    parallel_out = ((den == 0) & (num < 0)).any(1)
    return np.where((enter <= leave) & (enter > 0) & ~parallel_out, enter, INF)


def _halfspace(o: np.ndarray, d: np.ndarray, s: HalfSpace) -> np.ndarray:
    n = np.asarray(s.normal)
    den = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (s.offset - o @ n) / den
    return np.where((den < 0) & (t > 0), t, INF)


def _shape_t(o: np.ndarray, d: np.ndarray, s: Shape) -> np.ndarray:
    if isinstance(s, Sphere):
        return _sphere(o, d, s)
    if isinstance(s, Box):
        return _box(o, d, s)
    if isinstance(s, Cylinder):
        return _cylinder(o, d, s)
    if isinstance(s, Convex):
        return _convex(o, d, s)
    if isinstance(s, HalfSpace):
        return _halfspace(o, d, s)
    raise TypeError(s)


def ray_cast(world: World, origin: np.ndarray, dirs: np.ndarray, max_t: float) -> tuple[np.ndarray, np.ndarray]:
    """(t of the first hit (n,), instance id (n,)) for rays origin + t dirs; inf / 0 for no hit."""
    best = np.full(len(dirs), INF)
    ids = np.zeros(len(dirs), dtype=np.int64)
    for obj in world.objects:
        for s in obj.shapes:
            c, r = s.bounding_sphere()
            if np.isfinite(r) and np.linalg.norm(c - origin) - r > max_t:
                continue
            t = _shape_t(origin, dirs, s)
            closer = t < best
            best[closer] = t[closer]
            ids[closer] = obj.instance
    return best, ids


def oracle_frame(
    world: World, pose: np.ndarray, intr: Intrinsics, width: int, height: int, max_depth_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact (depth along the optical axis, ids) at pixel centres; nothing in range: max depth, 0."""
    cam = pixel_rays(intr, width, height)
    dirs = cam @ pose[:3, :3].T  # z component 1 in the camera: t is the depth
    t, ids = ray_cast(world, pose[:3, 3], dirs, max_t=max_depth_m * float(np.linalg.norm(cam, axis=1).max()))
    far = t > max_depth_m
    depth = np.where(far, max_depth_m, t)
    ids = np.where(far, 0, ids)
    return depth.reshape(height, width), ids.reshape(height, width)
