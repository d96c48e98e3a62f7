"""A simulated world in 3-D: its obstacles as boxes, capsules, spheres and hull meshes.

Rods and wires are cylinders in the simulator and capsules here (Rerun has no cylinder);
the caps add one radius at each end, a few millimetres for a thin obstacle. Thin obstacles
are drawn bright yellow as in depthkit's pictures, the rest grey.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from depthkit.sim.shapes import Box, Convex, Cylinder, Sphere
from depthkit.sim.world import World
from depthkit.view.rrd import require_rerun

__all__ = ["THIN_COLOR", "log_world", "z_to"]

THIN_COLOR = (255, 230, 0)
LARGE_COLOR = (150, 150, 160)


def z_to(direction: np.ndarray) -> np.ndarray:
    """The quaternion (x, y, z, w) that turns +z onto `direction`."""
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    axis = np.cross([0.0, 0.0, 1.0], d)
    s, c = float(np.linalg.norm(axis)), float(d[2])
    if s < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0]) if c < 0 else np.array([0.0, 0.0, 0.0, 1.0])
    return np.asarray(Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_quat())


def log_world(rec: Any, entity: str, world: World) -> dict[str, int]:
    """Log `world`'s obstacles (static) under `entity`; returns how many of each kind."""
    rr = require_rerun()
    boxes: dict[str, list[Any]] = {"centers": [], "half": [], "quat": [], "color": [], "label": []}
    caps: dict[str, list[Any]] = {"a": [], "len": [], "r": [], "quat": [], "color": [], "label": []}
    spheres: dict[str, list[Any]] = {"c": [], "r": [], "color": []}
    verts: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    colors: list[np.ndarray] = []
    offset = 0
    for obj in world.objects:
        color = THIN_COLOR if obj.thin else LARGE_COLOR
        label = f"{obj.label} #{obj.instance}" + (" (thin)" if obj.thin else "")
        for shape in obj.shapes:
            if isinstance(shape, Box):
                boxes["centers"].append(shape.center)
                boxes["half"].append(shape.half)
                boxes["quat"].append(Rotation.from_matrix(np.asarray(shape.rotation)).as_quat())
                boxes["color"].append(color)
                boxes["label"].append(label)
            elif isinstance(shape, Cylinder):
                a, b = np.asarray(shape.a), np.asarray(shape.b)
                caps["a"].append(a)
                caps["len"].append(float(np.linalg.norm(b - a)))
                caps["r"].append(shape.radius)
                caps["quat"].append(z_to(b - a))
                caps["color"].append(color)
                caps["label"].append(label)
            elif isinstance(shape, Sphere):
                spheres["c"].append(shape.center)
                spheres["r"].append(shape.radius)
                spheres["color"].append(color)
            elif isinstance(shape, Convex):
                v, f = shape.mesh()
                verts.append(v)
                faces.append(f + offset)
                colors.append(np.tile(np.asarray(color, np.uint8), (len(v), 1)))
                offset += len(v)
    if boxes["centers"]:
        rec.log(
            f"{entity}/boxes",
            rr.Boxes3D(
                centers=boxes["centers"],
                half_sizes=boxes["half"],
                quaternions=boxes["quat"],
                colors=boxes["color"],
                labels=boxes["label"],
                fill_mode="solid",
                show_labels=False,
            ),
            static=True,
        )
    if caps["a"]:
        rec.log(
            f"{entity}/capsules",
            rr.Capsules3D(
                lengths=caps["len"],
                radii=caps["r"],
                translations=caps["a"],
                quaternions=caps["quat"],
                colors=caps["color"],
                labels=caps["label"],
                show_labels=False,
            ),
            static=True,
        )
    if spheres["c"]:
        rec.log(
            f"{entity}/spheres",
            rr.Points3D(spheres["c"], radii=spheres["r"], colors=spheres["color"]),
            static=True,
        )
    if verts:
        rec.log(
            f"{entity}/hulls",
            rr.Mesh3D(
                vertex_positions=np.concatenate(verts),
                triangle_indices=np.concatenate(faces),
                vertex_colors=np.concatenate(colors),
            ),
            static=True,
        )
    return {
        "boxes": len(boxes["centers"]),
        "capsules": len(caps["a"]),
        "spheres": len(spheres["c"]),
        "hulls": len(verts),
    }
