from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from depthkit.sim.render import Renderer
from depthkit.sim.world import WorldConfig
from depthkit.vehicle.camera import camera_intrinsics

W, H, MAX_DEPTH = 480, 270, 10.0
INTR = camera_intrinsics(W, H)


def small_config(seed: int = 0, preset: str = "dense", **kw: Any) -> WorldConfig:
    """A world of three 16 m x 12 m sections, denser than the presets so that every frame is busy."""
    args: dict[str, Any] = {"section_length_m": 16.0, "section_width_m": 12.0, "radii": (4.0, 4.0, 2.0, 1.5)}
    args.update(kw)
    return WorldConfig(preset=preset, seed=seed, **args)


@pytest.fixture(scope="session")
def renderer() -> Iterator[Renderer]:
    with Renderer(W, H, INTR, MAX_DEPTH) as r:
        yield r
