"""Procedural worlds as in the paper's simulation study, seeded and deterministic.

A world is three 50 m x 50 m sections placed one after another along +x: section 1 holds
large obstacles only (Poisson-disc radius r1), section 2 large (r2) and thin (r3) obstacles
sampled independently, section 3 thin obstacles only (r4). Large obstacles are boxes,
cylinders, spheres, irregular convex hulls and walls; thin ones (1 to 5 cm cross-section)
are vertical and tilted rods, horizontal wires and branch-like polylines. The ground is the
half-space z <= 0; corridors add side walls and a ceiling. Every object has an instance id
(1, 2, ...), a label, its true cross-section and ``thin`` = cross-section < 5 cm.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from functools import cached_property
from typing import Any

import numpy as np

from depthkit.sim.collision import CollisionModel
from depthkit.sim.poisson import poisson_disc
from depthkit.sim.shapes import Box, Convex, Cylinder, HalfSpace, Shape, Sphere, rotation_z, shape_from_dict

__all__ = ["PRESETS", "THIN_LIMIT_M", "World", "WorldConfig", "WorldObject", "generate_world", "preset_config"]

THIN_LIMIT_M = 0.05
PRESETS: dict[str, tuple[float, float, float, float]] = {
    "sparse": (6.5, 6.5, 4.5, 3.5),
    "medium": (6.25, 6.25, 3.5, 3.0),
    "dense": (6.0, 6.0, 3.0, 2.5),
}
MAX_OBJECTS = 60000  # instance ids are uint16
# config fields that are (low, high) ranges in metres
RANGE_FIELDS = (
    "large_size_m",
    "large_height_m",
    "wall_length_m",
    "wall_thickness_m",
    "thin_width_m",
    "thin_length_m",
    "wire_height_m",
)
# Grounded obstacles reach this far below z = 0, so that no face lies in the ground plane
# (coplanar faces would make the visible id depend on drawing order).
SINK_M = 0.1


def _pair(v: Any) -> tuple[float, float]:
    return float(v[0]), float(v[1])


@dataclass(frozen=True)
class WorldConfig:
    """Every size of a world, in metres and degrees; `radii` are (r1, r2, r3, r4)."""

    preset: str = "medium"
    seed: int = 0
    radii: tuple[float, float, float, float] = PRESETS["medium"]
    section_length_m: float = 50.0
    section_width_m: float = 50.0
    large_size_m: tuple[float, float] = (0.5, 3.0)
    large_height_m: tuple[float, float] = (1.5, 6.0)
    wall_length_m: tuple[float, float] = (3.0, 8.0)
    wall_thickness_m: tuple[float, float] = (0.15, 0.4)
    large_shapes: dict[str, float] = field(
        default_factory=lambda: {"box": 0.3, "cylinder": 0.2, "sphere": 0.15, "convex": 0.2, "wall": 0.15}
    )
    thin_width_m: tuple[float, float] = (0.01, 0.05)
    thin_length_m: tuple[float, float] = (2.0, 5.0)
    rod_tilt_deg: float = 30.0
    wire_height_m: tuple[float, float] = (0.5, 4.0)
    branch_segments: tuple[int, int] = (3, 6)
    thin_shapes: dict[str, float] = field(
        default_factory=lambda: {"rod": 0.45, "tilted_rod": 0.2, "wire": 0.2, "branch": 0.15}
    )
    ground: bool = True
    side_walls: bool = False
    ceiling_m: float | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> WorldConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown world config keys: {', '.join(sorted(unknown))}")
        kw: dict[str, Any] = dict(d)
        for k in RANGE_FIELDS:
            if k in kw:
                kw[k] = _pair(kw[k])
        if "radii" in kw:
            kw["radii"] = tuple(float(r) for r in kw["radii"])
        if "branch_segments" in kw:
            kw["branch_segments"] = (int(kw["branch_segments"][0]), int(kw["branch_segments"][1]))
        return cls(**kw)

    def validate(self) -> None:
        """Raise ValueError (one line) if these sizes make no world."""
        if len(self.radii) != 4:
            raise ValueError(f"radii must be four numbers (r1, r2, r3, r4), got {len(self.radii)}")
        length, width = self.section_length_m, self.section_width_m
        if not (length > 0 and width > 0):
            raise ValueError(f"section size must be positive, got {length} x {width} m")
        for name, r in zip(("r1", "r2", "r3", "r4"), self.radii, strict=True):
            if not (r > 0 and math.isfinite(r)):
                raise ValueError(f"Poisson-disc radius {name} must be positive, got {r}")
            if r > min(length, width):
                raise ValueError(f"Poisson-disc radius {name}={r} m fits nothing in a {length} x {width} m section")
        est = sum(length * width / (r * r) for r in self.radii)
        if est > MAX_OBJECTS:
            raise ValueError(f"radii {tuple(self.radii)} would place about {int(est)} objects, more than {MAX_OBJECTS}")
        for name in RANGE_FIELDS:
            lo, hi = getattr(self, name)
            if not (0 < lo <= hi and math.isfinite(hi)):
                raise ValueError(f"{name} must be a range 0 < low <= high, got ({lo}, {hi})")
        if self.thin_width_m[1] > THIN_LIMIT_M:
            raise ValueError(f"thin_width_m must stay within {THIN_LIMIT_M} m, got {self.thin_width_m[1]}")
        if self.large_size_m[0] < THIN_LIMIT_M or self.wall_thickness_m[0] < THIN_LIMIT_M:
            raise ValueError(f"large obstacles must be at least {THIN_LIMIT_M} m across")
        lo_seg, hi_seg = self.branch_segments
        if not (1 <= lo_seg <= hi_seg):
            raise ValueError(f"branch_segments must be 1 <= low <= high, got {self.branch_segments}")
        for name, weights in (("large_shapes", self.large_shapes), ("thin_shapes", self.thin_shapes)):
            if not weights or any(w < 0 for w in weights.values()) or sum(weights.values()) <= 0:
                raise ValueError(f"{name} needs non-negative weights with a positive sum")
        if self.ceiling_m is not None and not self.ceiling_m > 0:
            raise ValueError(f"ceiling height must be positive, got {self.ceiling_m}")


def preset_config(preset: str, seed: int = 0, **overrides: Any) -> WorldConfig:
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r} (choose from {', '.join(PRESETS)})")
    return WorldConfig(preset=preset, seed=seed, radii=PRESETS[preset], **overrides)


@dataclass(frozen=True)
class WorldObject:
    instance: int
    label: str
    width_m: float
    thin: bool
    shapes: tuple[Shape, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "instance": self.instance,
            "label": self.label,
            "width_m": self.width_m,
            "thin": self.thin,
            "shapes": [s.to_dict() for s in self.shapes],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> WorldObject:
        return cls(
            int(d["instance"]),
            str(d["label"]),
            float(d["width_m"]),
            bool(d["thin"]),
            tuple(shape_from_dict(s) for s in d["shapes"]),
        )


@dataclass(frozen=True)
class World:
    name: str
    config: WorldConfig
    objects: tuple[WorldObject, ...]
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]]

    @cached_property
    def collision(self) -> CollisionModel:
        shapes = [s for o in self.objects for s in o.shapes]
        inst = [o.instance for o in self.objects for _ in o.shapes]
        return CollisionModel(shapes, inst)

    def signed_distance(self, points: np.ndarray, limit: float | None = None) -> np.ndarray:
        """Exact signed distance (m) from each point (n, 3) to the nearest solid (up to `limit` if given)."""
        return self.collision.signed_distance(points, limit)

    def object(self, instance: int) -> WorldObject:
        return self.objects[instance - 1]

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "config": self.config.to_dict(),
            "bounds": [list(b) for b in self.bounds],
            "objects": [o.to_dict() for o in self.objects],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> World:
        lo, hi = d["bounds"]
        return cls(
            str(d["name"]),
            WorldConfig.from_dict(d["config"]),
            tuple(WorldObject.from_dict(o) for o in d["objects"]),
            (tuple(float(x) for x in lo), tuple(float(x) for x in hi)),  # type: ignore[arg-type]
        )


def _t3(v: np.ndarray) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


def _rot(m: np.ndarray) -> tuple[tuple[float, float, float], ...]:
    return tuple(_t3(r) for r in m)


def _choose(rng: np.random.Generator, weights: dict[str, float]) -> str:
    names = sorted(weights)
    p = np.array([weights[n] for n in names], dtype=np.float64)
    return names[int(rng.choice(len(names), p=p / p.sum()))]


def _convex_width(c: Convex) -> float:
    """Smallest extent over face normals: the polytope's minimal width (to within its face set)."""
    v = np.asarray(c.vertices)
    n, _ = c.planes()
    proj = v @ n.T
    return float((proj.max(0) - proj.min(0)).min())


def _large(rng: np.random.Generator, cfg: WorldConfig, x: float, y: float) -> tuple[str, float, tuple[Shape, ...]]:
    kind = _choose(rng, cfg.large_shapes)
    size = rng.uniform(*cfg.large_size_m)
    h = rng.uniform(*cfg.large_height_m)
    yaw = rng.uniform(0, 2 * math.pi)
    if kind == "box":
        sx, sy = size, rng.uniform(*cfg.large_size_m)
        half = (sx / 2, sy / 2, (h + SINK_M) / 2)
        return "box", min(sx, sy), (Box((x, y, (h - SINK_M) / 2), _rot(rotation_z(yaw)), half),)
    if kind == "cylinder":
        r = size / 2
        return "cylinder", 2 * r, (Cylinder((x, y, -SINK_M), (x, y, h), r, sections=max(24, int(48 * r))),)
    if kind == "sphere":
        r = size / 2
        z = r + rng.uniform(0.0, max(0.0, cfg.large_height_m[1] - 2 * r))
        return "sphere", 2 * r, (Sphere((x, y, z), r, subdivisions=3 if r < 0.75 else 4),)
    if kind == "convex":
        n = int(rng.integers(10, 20))
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        d *= rng.uniform(0.6, 1.0, size=(n, 1))
        pts = d * np.array([size / 2, rng.uniform(*cfg.large_size_m) / 2, h / 2]) @ rotation_z(yaw).T
        pts += np.array([x, y, h / 2])
        pts[:, 2] = np.where(pts[:, 2] < 0.0, -SINK_M, pts[:, 2])
        hull = Convex.hull(pts)
        return "rock", _convex_width(hull), (hull,)
    length = rng.uniform(*cfg.wall_length_m)
    t = rng.uniform(*cfg.wall_thickness_m)
    return "wall", t, (Box((x, y, (h - SINK_M) / 2), _rot(rotation_z(yaw)), (length / 2, t / 2, (h + SINK_M) / 2)),)


def _unit(theta: float, phi: float) -> np.ndarray:
    return np.array([math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)])


def _thin(rng: np.random.Generator, cfg: WorldConfig, x: float, y: float) -> tuple[str, float, tuple[Shape, ...]]:
    kind = _choose(rng, cfg.thin_shapes)
    w = float(rng.uniform(*cfg.thin_width_m))
    r = w / 2
    length = rng.uniform(*cfg.thin_length_m)
    base = np.array([x, y, -SINK_M])
    if kind == "rod":
        return "rod", w, (Cylinder(_t3(base), _t3(base + np.array([0.0, 0.0, length])), r),)
    if kind == "tilted_rod":
        tilt = math.radians(rng.uniform(5.0, max(5.0, cfg.rod_tilt_deg)))
        top = base + length * _unit(tilt, rng.uniform(0, 2 * math.pi))
        return "rod", w, (Cylinder(_t3(base), _t3(top), r),)
    if kind == "wire":
        z = rng.uniform(*cfg.wire_height_m)
        d = length * np.array([math.cos(yaw := rng.uniform(0, 2 * math.pi)), math.sin(yaw), 0.0]) / 2
        c = np.array([x, y, z])
        return "wire", w, (Cylinder(_t3(c - d), _t3(c + d), r),)
    n_seg = int(rng.integers(cfg.branch_segments[0], cfg.branch_segments[1] + 1))
    p = np.array([x, y, rng.uniform(*cfg.wire_height_m)])
    theta, phi = rng.uniform(0.3, 2.8), rng.uniform(0, 2 * math.pi)
    shapes: list[Shape] = []
    for i in range(n_seg):
        q = p + (length / n_seg) * _unit(theta, phi)
        q[2] = max(q[2], r)
        shapes.append(Cylinder(_t3(p), _t3(q), r))
        if i:
            shapes.append(Sphere(_t3(p), r, subdivisions=1))
        p, theta, phi = q, float(np.clip(theta + rng.normal(0, 0.4), 0.2, 2.9)), phi + float(rng.normal(0, 0.6))
    return "branch", w, tuple(shapes)


def generate_world(config: WorldConfig, name: str | None = None) -> World:
    """Build the world of `config`; the same config gives the same world, bit for bit."""
    config.validate()
    rng = np.random.default_rng(config.seed)
    length, width = config.section_length_m, config.section_width_m
    r1, r2, r3, r4 = config.radii
    layout: list[tuple[int, str, float]] = [(0, "large", r1), (1, "large", r2), (1, "thin", r3), (2, "thin", r4)]
    placed: list[tuple[str, float, tuple[Shape, ...]]] = []
    for section, kind, radius in layout:
        for px, py in poisson_disc(length, width, radius, rng):
            x, y = section * length + float(px), float(py) - width / 2
            placed.append(_large(rng, config, x, y) if kind == "large" else _thin(rng, config, x, y))
    top = max(config.large_height_m[1], config.thin_length_m[1], config.wire_height_m[1]) + 1.0
    if config.ceiling_m is not None:
        top = config.ceiling_m
        placed.append(("ceiling", 3 * length, (HalfSpace((0.0, 0.0, -1.0), -config.ceiling_m),)))
    if config.side_walls:
        placed.append(("wall", 3 * length, (HalfSpace((0.0, 1.0, 0.0), -width / 2),)))
        placed.append(("wall", 3 * length, (HalfSpace((0.0, -1.0, 0.0), -width / 2),)))
    if config.ground:
        placed.append(("ground", 3 * length, (HalfSpace((0.0, 0.0, 1.0), 0.0),)))
    if len(placed) > MAX_OBJECTS:
        raise ValueError(f"the world has {len(placed)} objects, more than {MAX_OBJECTS} instance ids")
    objects = tuple(
        WorldObject(i + 1, label, float(w), bool(w < THIN_LIMIT_M), shapes)
        for i, (label, w, shapes) in enumerate(placed)
    )
    bounds = ((0.0, -width / 2, 0.0), (3 * length, width / 2, float(top)))
    return World(name or f"{config.preset}-{config.seed}", config, objects, bounds)
