"""The vehicle that episodes are collected with and courses are flown by.

Its dynamics (`Robot`), its camera's field of view, the motion primitives it flies and the
collision test are the lower layer that `depthkit.episodes`, `depthkit.planning` and
`depthkit.navigation` share; nothing here imports them.
"""

from depthkit.vehicle.camera import HFOV_DEG, VFOV_DEG, camera_intrinsics
from depthkit.vehicle.collision import collides, fly_step, step_collision
from depthkit.vehicle.dynamics import Robot, RobotConfig, RobotState, Timing, collision_substeps, yaw_matrix
from depthkit.vehicle.errors import VehicleError
from depthkit.vehicle.primitives import (
    PrimitiveLibrary,
    from_reference,
    primitive_action,
    random_reference,
    sample_primitive,
    to_reference,
)

__all__ = [
    "HFOV_DEG",
    "VFOV_DEG",
    "PrimitiveLibrary",
    "Robot",
    "RobotConfig",
    "RobotState",
    "Timing",
    "VehicleError",
    "camera_intrinsics",
    "collides",
    "collision_substeps",
    "fly_step",
    "from_reference",
    "primitive_action",
    "random_reference",
    "sample_primitive",
    "step_collision",
    "to_reference",
    "yaw_matrix",
]
