"""The vehicle's depth camera: a RealSense D455, 87° x 58° field of view.

One place for the field of view, so that the rendered images, the intrinsics stored with
them, the primitives the planner scores and the primitives the collector samples all agree
on what the camera can see.
"""

from __future__ import annotations

from depthkit.geometry import Intrinsics

__all__ = ["HFOV_DEG", "VFOV_DEG", "camera_intrinsics"]

HFOV_DEG = 87.0  # D455 depth, horizontal
VFOV_DEG = 58.0  # D455 depth, vertical


def camera_intrinsics(width: int, height: int, hfov_deg: float = HFOV_DEG) -> Intrinsics:
    """Pinhole intrinsics of the camera at `width` x `height` (square pixels, centred)."""
    return Intrinsics.from_fov(width, height, hfov_deg)
