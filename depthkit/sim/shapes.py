"""Solid primitives of simulated worlds: exact signed distance and render meshes.

Every primitive is a closed solid. ``signed_distance`` is exact (negative inside) and
vectorised over an ``(n, 3)`` array of points; ``mesh`` tessellates the solid for
rendering (cylinders and spheres as inscribed polyhedra, fine enough that their surface
lies within a few millimetres of the true one). Half-spaces (ground, ceiling, corridor
walls) are tessellated as one large quad over given bounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import trimesh

__all__ = [
    "Box",
    "Convex",
    "Cylinder",
    "HalfSpace",
    "Shape",
    "Sphere",
    "point_triangle_distance",
    "rotation_z",
    "shape_from_dict",
]

Mesh = tuple[np.ndarray, np.ndarray]  # (V, 3) float64 vertices, (F, 3) int64 faces


class Shape(Protocol):
    @property
    def kind(self) -> str: ...

    def signed_distance(self, points: np.ndarray) -> np.ndarray: ...

    def mesh(self, bounds: np.ndarray | None = None) -> Mesh: ...

    def bounding_sphere(self) -> tuple[np.ndarray, float]: ...

    def to_dict(self) -> dict[str, Any]: ...


def rotation_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _arr(values: Any) -> np.ndarray:
    return np.asarray(values, dtype=np.float64)


@dataclass(frozen=True)
class Box:
    """An oriented box: centre, rotation (world from box, 3x3) and half extents."""

    center: tuple[float, float, float]
    rotation: tuple[tuple[float, float, float], ...]
    half: tuple[float, float, float]
    kind: str = "box"

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        q = np.abs((points - _arr(self.center)) @ _arr(self.rotation)) - _arr(self.half)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        return outside + np.minimum(q.max(axis=-1), 0.0)

    def mesh(self, bounds: np.ndarray | None = None) -> Mesh:
        b = trimesh.creation.box(extents=2.0 * _arr(self.half))
        v = np.asarray(b.vertices) @ _arr(self.rotation).T + _arr(self.center)
        return v, np.asarray(b.faces, dtype=np.int64)

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        return _arr(self.center), float(np.linalg.norm(self.half))

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "center": list(self.center),
            "rotation": [list(r) for r in self.rotation],
            "half": list(self.half),
        }


@dataclass(frozen=True)
class Cylinder:
    """A capped cylinder from `a` to `b` (axis end points) with a radius."""

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float
    sections: int = 16
    kind: str = "cylinder"

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        a, b = _arr(self.a), _arr(self.b)
        ba = b - a
        length = float(np.linalg.norm(ba))
        axis = ba / length
        pa = points - a
        along = pa @ axis
        radial = np.linalg.norm(pa - along[..., None] * axis, axis=-1) - self.radius
        axial = np.abs(along - 0.5 * length) - 0.5 * length
        outside = np.hypot(np.maximum(radial, 0.0), np.maximum(axial, 0.0))
        return outside + np.minimum(np.maximum(radial, axial), 0.0)

    def mesh(self, bounds: np.ndarray | None = None) -> Mesh:
        a, b = _arr(self.a), _arr(self.b)
        c = trimesh.creation.cylinder(radius=self.radius, segment=np.stack([a, b]), sections=self.sections)
        return np.asarray(c.vertices), np.asarray(c.faces, dtype=np.int64)

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        a, b = _arr(self.a), _arr(self.b)
        return 0.5 * (a + b), float(np.hypot(0.5 * np.linalg.norm(b - a), self.radius))

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "a": list(self.a),
            "b": list(self.b),
            "radius": self.radius,
            "sections": self.sections,
        }


@dataclass(frozen=True)
class Sphere:
    center: tuple[float, float, float]
    radius: float
    subdivisions: int = 3
    kind: str = "sphere"

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        return np.linalg.norm(points - _arr(self.center), axis=-1) - self.radius

    def mesh(self, bounds: np.ndarray | None = None) -> Mesh:
        s = trimesh.creation.icosphere(subdivisions=self.subdivisions, radius=self.radius)
        return np.asarray(s.vertices) + _arr(self.center), np.asarray(s.faces, dtype=np.int64)

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        return _arr(self.center), float(self.radius)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "center": list(self.center),
            "radius": self.radius,
            "subdivisions": self.subdivisions,
        }


def point_triangle_distance(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Distance from each of `points` (n, 3) to each triangle of `tri` (m, 3, 3): (n, m)."""
    p = points[:, None, :]
    a, b, c = tri[None, :, 0], tri[None, :, 1], tri[None, :, 2]
    ab, ac = b - a, c - a
    n = np.cross(ab, ac)
    n_len2 = np.maximum((n * n).sum(-1), 1e-300)
    # Inside the triangle's prism: distance to the plane.
    ap = p - a
    u = (np.cross(ap, ac) * n).sum(-1) / n_len2
    v = (np.cross(ab, ap) * n).sum(-1) / n_len2
    plane = np.abs((ap * n).sum(-1)) / np.sqrt(n_len2)
    best = np.where((u >= 0) & (v >= 0) & (u + v <= 1), plane, np.inf)
    for e0, e1 in ((a, b), (b, c), (c, a)):
        e = e1 - e0
        t = np.clip(((p - e0) * e).sum(-1) / np.maximum((e * e).sum(-1), 1e-300), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (e0 + t[..., None] * e), axis=-1))
    return best


@dataclass(frozen=True)
class Convex:
    """A convex polyhedron: the hull of `vertices` (triangulated, outward faces)."""

    vertices: tuple[tuple[float, float, float], ...]
    faces: tuple[tuple[int, int, int], ...]
    kind: str = "convex"

    @staticmethod
    def hull(points: np.ndarray) -> Convex:
        h = trimesh.convex.convex_hull(points)
        h.fix_normals()
        v = tuple((float(x), float(y), float(z)) for x, y, z in np.asarray(h.vertices))
        f = tuple((int(i), int(j), int(k)) for i, j, k in np.asarray(h.faces))
        return Convex(v, f)

    def planes(self) -> tuple[np.ndarray, np.ndarray]:
        """Outward unit normals (m, 3) and offsets (m,): inside is n.p <= d for all faces."""
        tri = _arr(self.vertices)[np.asarray(self.faces)]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return n, (n * tri[:, 0]).sum(-1)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        n, d = self.planes()
        inside = (points @ n.T - d).max(axis=-1)
        tri = _arr(self.vertices)[np.asarray(self.faces)]
        out = inside.copy()
        idx = np.flatnonzero(inside > 0)
        if idx.size:
            out[idx] = point_triangle_distance(points[idx], tri).min(axis=1)
        return out

    def mesh(self, bounds: np.ndarray | None = None) -> Mesh:
        return _arr(self.vertices), np.asarray(self.faces, dtype=np.int64)

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        v = _arr(self.vertices)
        c = 0.5 * (v.min(0) + v.max(0))
        return c, float(np.linalg.norm(v - c, axis=1).max())

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "vertices": [list(v) for v in self.vertices], "faces": [list(f) for f in self.faces]}


@dataclass(frozen=True)
class HalfSpace:
    """The solid ``normal . p <= offset`` (unit normal), e.g. the ground below z = 0."""

    normal: tuple[float, float, float]
    offset: float
    kind: str = "halfspace"

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        return points @ _arr(self.normal) - self.offset

    def mesh(self, bounds: np.ndarray | None = None) -> Mesh:
        """One quad, the plane clipped to the box `bounds` (2, 3); faces look out of the solid."""
        if bounds is None:
            raise ValueError("a half-space needs bounds to be tessellated")
        n = _arr(self.normal)
        k = int(np.argmax(np.abs(n)))
        i, j = [a for a in range(3) if a != k]
        lo, hi = bounds
        corners = np.array([[lo[i], lo[j]], [hi[i], lo[j]], [hi[i], hi[j]], [lo[i], hi[j]]])
        v = np.zeros((4, 3))
        v[:, i], v[:, j] = corners[:, 0], corners[:, 1]
        v[:, k] = (self.offset - v[:, i] * n[i] - v[:, j] * n[j]) / n[k]
        faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
        tri = v[faces[0]]
        if np.dot(np.cross(tri[1] - tri[0], tri[2] - tri[0]), n) < 0:
            faces = faces[:, ::-1].copy()
        return v, faces

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        return np.zeros(3), float("inf")

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "normal": list(self.normal), "offset": self.offset}


def shape_from_dict(d: dict[str, Any]) -> Shape:
    kind = d["kind"]
    if kind == "box":
        return Box(tuple(d["center"]), tuple(tuple(r) for r in d["rotation"]), tuple(d["half"]))
    if kind == "cylinder":
        return Cylinder(tuple(d["a"]), tuple(d["b"]), float(d["radius"]), int(d["sections"]))
    if kind == "sphere":
        return Sphere(tuple(d["center"]), float(d["radius"]), int(d["subdivisions"]))
    if kind == "convex":
        return Convex(tuple(tuple(v) for v in d["vertices"]), tuple(tuple(f) for f in d["faces"]))
    if kind == "halfspace":
        return HalfSpace(tuple(d["normal"]), float(d["offset"]))
    raise ValueError(f"unknown shape kind {kind!r}")
