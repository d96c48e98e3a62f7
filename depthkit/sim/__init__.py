"""Simulated scenes: procedural worlds, their collision model and offscreen depth + id rendering."""

from depthkit.sim.poses import CameraPose, camera_matrix, sample_poses
from depthkit.sim.render import OpenGLUnavailableError, Renderer
from depthkit.sim.world import PRESETS, THIN_LIMIT_M, World, WorldConfig, WorldObject, generate_world, preset_config

__all__ = [
    "PRESETS",
    "THIN_LIMIT_M",
    "CameraPose",
    "OpenGLUnavailableError",
    "Renderer",
    "World",
    "WorldConfig",
    "WorldObject",
    "camera_matrix",
    "generate_world",
    "preset_config",
    "sample_poses",
]
