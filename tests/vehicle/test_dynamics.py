from __future__ import annotations

import numpy as np
import pytest

from depthkit.vehicle.camera import HFOV_DEG, VFOV_DEG, camera_intrinsics
from depthkit.vehicle.dynamics import Robot, RobotConfig, RobotState, Timing
from depthkit.vehicle.errors import VehicleError
from depthkit.vehicle.primitives import PrimitiveLibrary, primitive_action, sample_primitive


def fly(action, steps=30, state=None):
    robot = Robot()
    s = state or RobotState(position=np.array([0.0, 0.0, 2.0]))
    trace = []
    for _ in range(steps):
        path = robot.act(s, np.asarray(action, np.float32))
        trace.extend(path)
        s = path[-1]
    return s, trace


def test_steady_state_tracks_a_constant_reference() -> None:
    s, _ = fly([1.5, 0.0, 0.3, 0.0])
    np.testing.assert_allclose(s.partial()[:3], [1.5, 0.0, 0.3], atol=1e-3)
    assert abs(s.roll) < 1e-3 and abs(s.pitch) < 1e-3  # no acceleration left, level again


def test_pitch_and_roll_sign_conventions() -> None:
    robot = Robot()
    s0 = RobotState(position=np.array([0.0, 0.0, 2.0]))
    forward = robot.act(s0, np.array([2.0, 0, 0, 0], np.float32))[3]
    left = robot.act(s0, np.array([0, 2.0, 0, 0], np.float32))[3]
    assert forward.pitch > 0.05 and abs(forward.roll) < 1e-9  # nose down to speed up forward
    assert left.roll < -0.05 and abs(left.pitch) < 1e-9  # roll toward +y (left) is negative
    assert forward.velocity[0] > 0 and left.velocity[1] > 0


def test_acceleration_and_yaw_rate_limits() -> None:
    cfg = RobotConfig(max_accel=2.0, max_yaw_rate=0.5)
    robot = Robot(cfg, Timing())
    s = RobotState(position=np.array([0.0, 0.0, 2.0]))
    path = robot.act(s, np.array([2.0, 0.0, 0.0, 1.5], np.float32))
    dv = np.diff([p.velocity[0] for p in path]) / robot.timing.dt
    assert dv.max() <= 2.0 + 1e-9
    rates = np.array([p.yaw_rate for p in path])
    assert np.abs(rates).max() == pytest.approx(0.5)
    assert path[-1].yaw == pytest.approx(0.5 * robot.timing.action_dt, rel=0.05)


def test_action_is_in_the_vehicle_frame() -> None:
    s = RobotState(position=np.array([0.0, 0.0, 2.0]), yaw=np.pi / 2)
    end, _ = fly([1.0, 0.0, 0.0, 0.0], state=s)
    np.testing.assert_allclose(end.velocity, [0.0, 1.0, 0.0], atol=1e-3)  # forward is world +y


def test_primitive_library_shape_and_angles() -> None:
    lib = PrimitiveLibrary()
    seqs = lib.sequences(speed=1.5, horizon=15, pitch=np.radians(5))
    assert seqs.shape == (256, 15, 4)
    yaw, elev = lib.angles(np.radians(5))
    assert np.degrees(yaw).max() == pytest.approx(0.45 * HFOV_DEG) and np.degrees(elev).max() == pytest.approx(15)
    np.testing.assert_allclose(np.linalg.norm(seqs[:, 0, :3], axis=1), 1.5, atol=1e-5)
    np.testing.assert_allclose(seqs[:, 0, 3], yaw, atol=1e-6)
    a = primitive_action(0.0, 0.0, 2.0)
    np.testing.assert_allclose(a, [2.0, 0, 0, 0])
    rng = np.random.default_rng(0)
    samples = np.stack([sample_primitive(rng, 2.0) for _ in range(500)])
    assert (
        np.abs(samples[:, 3]).max() <= np.radians(HFOV_DEG / 2) and np.linalg.norm(samples[:, :3], axis=1).max() <= 2.0
    )


def test_impossible_parameters() -> None:
    with pytest.raises(VehicleError, match="horizon"):
        Timing(horizon=0)
    with pytest.raises(VehicleError, match="v-max"):
        Timing(v_max=0)
    with pytest.raises(VehicleError):
        RobotConfig(radius=-1)


def test_batched_rollout_is_the_step_by_step_flight() -> None:
    from depthkit.vehicle.primitives import from_reference, to_reference

    robot = Robot()
    rng = np.random.default_rng(4)
    start = RobotState(position=np.array([0.0, 0.0, 2.0]), velocity=np.array([1.2, -0.4, 0.1]), yaw=2.9)
    refs = np.stack([to_reference(sample_primitive(rng, 2.0), start.yaw) for _ in range(6)])
    refs[0, 3] = -2.9  # a yaw target across ±π
    got = robot.rollout_positions(start, refs, 12)
    assert got.shape == (6, 12, 6, 3)
    for k in range(6):
        s = start
        for step in range(12):
            path = robot.act(s, from_reference(refs[k], s.yaw))
            want = np.stack([p.position for p in path[::10]] + [path[-1].position])
            np.testing.assert_allclose(got[k, step], want, atol=1e-5)
            s = path[-1]


@pytest.mark.parametrize("pitch_deg", [0.0, 5.0, 11.5, -8.0, 30.0])
def test_primitive_library_has_one_level_row_at_any_pitch(pitch_deg: float) -> None:
    lib = PrimitiveLibrary()
    _yaw, elev = lib.angles(np.radians(pitch_deg))
    rows = elev.reshape(lib.n_elevation, lib.n_yaw)[:, 0]
    assert (rows == 0.0).sum() == 1  # v_z = 0 in exactly one row
    assert np.all(np.diff(rows) > 0)  # still ordered from descending to climbing
    seqs = lib.sequences(1.0, 15, np.radians(pitch_deg))
    assert (seqs[:, 0, 2] == 0.0).sum() == lib.n_yaw
    plain = PrimitiveLibrary(level_row=False).angles(np.radians(pitch_deg))[1].reshape(lib.n_elevation, -1)[:, 0]
    assert (np.abs(plain - rows) > 1e-12).sum() == 1  # only that row differs from the plain grid


def test_the_camera_is_a_d455() -> None:
    assert (HFOV_DEG, VFOV_DEG) == (87.0, 58.0)
    intr = camera_intrinsics(480, 270)
    assert intr.fx == pytest.approx(240 / np.tan(np.radians(43.5))) and intr.fy == intr.fx
    assert (intr.cx, intr.cy) == (239.5, 134.5)


def test_random_references_are_primitives_within_the_view_held_in_the_world_frame() -> None:
    from depthkit.vehicle.primitives import from_reference, random_reference

    state = RobotState(position=np.array([0.0, 0.0, 2.0]), yaw=1.0, pitch=0.1)
    rng = np.random.default_rng(3)
    refs = np.stack([random_reference(rng, 2.0, state) for _ in range(300)])
    seen = from_reference(refs, state.yaw)  # as the vehicle sees them when it starts to hold them
    assert np.abs(seen[:, 3]).max() <= np.radians(43.5) + 1e-6
    elevation = np.arctan2(seen[:, 2], np.hypot(seen[:, 0], seen[:, 1]))
    assert elevation.max() <= np.radians(29.0) - 0.1 + 1e-6 and elevation.min() >= -np.radians(29.0) - 0.1 - 1e-6
    assert np.linalg.norm(seen[:, :3], axis=1).max() <= 2.0 + 1e-6
    same = np.random.default_rng(3)
    np.testing.assert_array_equal(refs[0], random_reference(same, 2.0, state))
