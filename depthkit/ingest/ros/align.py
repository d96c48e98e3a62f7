"""Registering colour into the depth camera's frame, as librealsense's ``align`` to depth does.

Each valid depth pixel (at store size, with the store's depth intrinsics) is back-projected,
moved into the colour camera by the depth-to-colour extrinsics, projected with the colour
camera's own intrinsics and given the colour of the nearest colour pixel; pixels without
depth, or that land outside the colour image, get 0. Colour labels drawn on the stored
image then sit on the depth pixel at the same index. Distortion is not modelled (RealSense
colour streams are published rectified or with near-zero coefficients).

Extrinsics come from the recording: librealsense writes, per stream, the transform from the
extrinsics group's reference stream to it (``.../<Stream>_<i>/tf/<ref>``); ROS drivers
publish the optical frames in ``/tf_static`` and name them in each camera_info's header.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from depthkit.geometry import Intrinsics

__all__ = ["ColorAligner", "Extrinsics", "chain_transform", "extrinsics_from_transform"]


@dataclass(frozen=True)
class Extrinsics:
    """A rigid transform ``p_to = rotation @ p_from + translation`` (metres)."""

    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)

    @classmethod
    def identity(cls) -> Extrinsics:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_quaternion(cls, x: float, y: float, z: float, w: float, t: Sequence[float]) -> Extrinsics:
        n = float(np.sqrt(x * x + y * y + z * z + w * w))
        if not n > 0:
            raise ValueError("zero quaternion")
        x, y, z, w = x / n, y / n, z / n, w / n
        rot = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        return cls(rot, np.asarray(t, dtype=np.float64).reshape(3))

    def inverse(self) -> Extrinsics:
        rt = self.rotation.T
        return Extrinsics(rt, -rt @ self.translation)

    def then(self, other: Extrinsics) -> Extrinsics:
        """This transform followed by `other`."""
        return Extrinsics(other.rotation @ self.rotation, other.rotation @ self.translation + other.translation)

    def to_dict(self) -> dict[str, Any]:
        return {
            "rotation": [[float(v) for v in row] for row in self.rotation],
            "translation": [float(v) for v in self.translation],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Extrinsics:
        return cls(np.asarray(d["rotation"], dtype=np.float64), np.asarray(d["translation"], dtype=np.float64))


def extrinsics_from_transform(msg: Any) -> Extrinsics:
    """A ``geometry_msgs/Transform`` (or the ``transform`` of a TransformStamped)."""
    q, t = msg.rotation, msg.translation
    return Extrinsics.from_quaternion(float(q.x), float(q.y), float(q.z), float(q.w), (t.x, t.y, t.z))


def chain_transform(edges: dict[str, tuple[str, Extrinsics]], source: str, target: str) -> Extrinsics | None:
    """Transform from frame `source` to frame `target` through a tf tree, or None when unconnected.

    `edges` maps each child frame to (parent, child-to-parent transform), as ``/tf_static``
    holds them: a TransformStamped is the child's pose in its parent.
    """

    def to_root(frame: str) -> tuple[str, Extrinsics]:
        total = Extrinsics.identity()
        seen = {frame}
        while frame in edges:
            parent, t = edges[frame]
            total = total.then(t)
            frame = parent
            if frame in seen:  # a loop in a broken tree
                break
            seen.add(frame)
        return frame, total

    root_s, s_to_root = to_root(source.lstrip("/"))
    root_t, t_to_root = to_root(target.lstrip("/"))
    if root_s != root_t:
        return None
    return s_to_root.then(t_to_root.inverse())


class ColorAligner:
    """Colour sampled at each depth pixel of the store-sized depth image."""

    def __init__(
        self, depth_k: Intrinsics, hw: tuple[int, int], color_k: Intrinsics, depth_to_color: Extrinsics
    ) -> None:
        h, w = hw
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        rays = np.stack([(u - depth_k.cx) / depth_k.fx, (v - depth_k.cy) / depth_k.fy, np.ones_like(u)])
        rot = depth_to_color.rotation
        # in colour pixels, before the division by depth: a_i * z + b_i for i = x, y, w
        kc = np.array([[color_k.fx, 0, color_k.cx], [0, color_k.fy, color_k.cy], [0, 0, 1]])
        proj = kc @ rot
        self._a = np.einsum("ij,jhw->ihw", proj, rays).astype(np.float32)
        self._b = (kc @ depth_to_color.translation).astype(np.float32)
        self.hw = hw

    def __call__(self, depth_m: np.ndarray, color: np.ndarray) -> np.ndarray:
        """`color` (any size, the colour camera's image) registered to `depth_m` (store size, 0 invalid)."""
        z = np.asarray(depth_m, dtype=np.float32)
        a, b = self._a, self._b
        den = a[2] * z
        den += b[2]
        ok = z > 0
        ok &= den > 1e-6
        np.divide(1.0, den, out=den, where=ok)
        cu = a[0] * z
        cu += b[0]
        cu *= den
        cv = a[1] * z
        cv += b[1]
        cv *= den
        cu[~ok] = -2.0  # outside the image: the constant border, 0
        import cv2  # here, not at start-up: only recordings with extrinsics register colour

        # nearest colour pixel; what lands outside the colour image gets the border
        return cv2.remap(color, cu, cv, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
