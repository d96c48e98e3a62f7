"""Organised PointCloud2 clouds as the depth source."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1

from depthkit.errors import DepthkitError
from depthkit.geometry import Intrinsics
from depthkit.ingest.ros import IngestOptions, ingest_recording
from depthkit.ingest.ros.pointcloud import CloudFit, cloud_depth, cloud_intrinsics, cloud_xyz, fit_cloud
from depthkit.samples.ros import write_recording
from depthkit.samples.ros_messages import pointcloud_msg, points_msg, typestore_for
from tests.ingest.ros.helpers import (
    PERIOD,
    SRC_H,
    SRC_W,
    START,
    K,
    depth_metres,
    expected_depth,
    expected_intrinsics,
    small_store,
)


def _clouds_of(n: int) -> list[np.ndarray]:
    frames = depth_metres(n)
    for f in frames:
        f[30, 5:9] = np.nan  # no return: NaN, as drivers publish it
    return frames


@pytest.mark.parametrize("storage", ["ros1", "sqlite3"])
@pytest.mark.parametrize("camera_info", [True, False])
@pytest.mark.parametrize("axes", ["optical", "body"])
def test_organised_cloud_ingests_its_depth(tmp_path: Path, storage: str, camera_info: bool, axes: str) -> None:
    frames = _clouds_of(3)
    rec = write_recording(
        tmp_path / ("cloud.bag" if storage == "ros1" else "cloud_ros2"),
        frames,
        transport="points",
        storage=storage,  # type: ignore[arg-type]
        intrinsics=K,
        camera_info=camera_info,
        cloud_axes=axes,  # type: ignore[arg-type]
    )
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, rec)
    shard = store.shard(result.shard_id)
    assert shard.extra["depth_transport"] == "pointcloud2" and shard.extra["depth_topic"].endswith("/depth/points")
    assert shard.extra["depth_units_m"] is None and shard.extra["depth_encoding"] == "pointcloud2"
    assert shard.extra["cloud_axes"] == axes and f"point cloud in {axes} axes" in result.message
    assert shard.extra["intrinsics_from"] == ("camera_info" if camera_info else "pointcloud")
    got = shard.read(["depth", "valid", "timestamp_ns"])
    for i, frame in enumerate(frames):
        want, valid = expected_depth(np.nan_to_num(frame, nan=0.0))
        np.testing.assert_array_equal(got["valid"][i], valid)
        np.testing.assert_allclose(got["depth"][i] / 1000.0, want, atol=0.0006)
    np.testing.assert_array_equal(got["timestamp_ns"], START + (np.arange(3) + 1) * PERIOD)
    exp = expected_intrinsics()  # fitted from the points, they come out as the camera's
    assert shard.intrinsics.fx == pytest.approx(exp.fx, rel=1e-4) and shard.intrinsics.cy == pytest.approx(
        exp.cy, abs=1e-3
    )


@pytest.mark.parametrize("axes", ["optical", "body"])
def test_fitted_intrinsics_match_the_camera(axes: str) -> None:
    ts = typestore_for(1)
    msg = pointcloud_msg(ts, 1, START, depth_metres(1)[0], K, axes)  # type: ignore[arg-type]
    x, y, z = cloud_xyz(msg)
    fit = fit_cloud(x, y, z)
    assert isinstance(fit, CloudFit) and fit.axes == axes and fit.size == depth_metres(1)[0].shape
    k = fit.intrinsics
    np.testing.assert_allclose([k.fx, k.fy, k.cx, k.cy], K, rtol=1e-4)
    assert fit.residual_px < 0.01  # float32 points of a pinhole camera
    assert cloud_intrinsics(x, y, z, axes) == k  # type: ignore[arg-type]
    assert cloud_intrinsics(x[:1], y[:1], z[:1], axes) is None  # type: ignore[arg-type]
    depth = cloud_depth(x, y, z, fit.axes)
    want = depth_metres(1)[0]
    np.testing.assert_allclose(np.nan_to_num(depth), want, atol=1e-6)


def test_the_other_convention_does_not_fit() -> None:
    """A body cloud read as optical: its heights are no depth, the fit says so."""
    msg = pointcloud_msg(typestore_for(1), 1, START, depth_metres(1)[0], K, "body")
    x, y, z = cloud_xyz(msg)
    assert cloud_intrinsics(x, y, z, "optical") is None  # half the points are below the camera (z < 0)
    above = np.abs(z)  # all above it: in front in both conventions, only the body one is a camera
    fit = fit_cloud(x, y, above)
    assert isinstance(fit, str) and "residual" in fit


def _write_points(path: Path, clouds: list[np.ndarray]) -> Path:
    """A ROS1 bag of organised clouds of arbitrary (h, w, 3) points, through rosbags' writer."""
    ts = typestore_for(1)
    msgtype = "sensor_msgs/msg/PointCloud2"
    with Writer1(path) as w:
        conn = w.add_connection("/camera/depth/points", msgtype, typestore=ts)
        for i, xyz in enumerate(clouds):
            t = START + (i + 1) * PERIOD
            w.write(conn, t, bytes(ts.serialize_ros1(points_msg(ts, 1, t, xyz, "camera_link"), msgtype)))
    return path


@pytest.mark.parametrize("intrinsics", [None, Intrinsics(*K)])
def test_cloud_of_no_camera_is_refused(tmp_path: Path, intrinsics: Intrinsics | None) -> None:
    rng = np.random.default_rng(3)
    clouds = [rng.uniform(0.5, 5.0, (SRC_H, SRC_W, 3)).astype(np.float32) for _ in range(4)]
    rec = _write_points(tmp_path / "noise.bag", clouds)
    store = small_store(tmp_path / "s.zarr")
    pattern = (
        r"noise\.bag: /camera/depth/points: point cloud fits no pinhole camera in optical .* body .*axes \(optical: "
    )
    with pytest.raises(DepthkitError, match=pattern) as err:
        ingest_recording(store, rec, IngestOptions(intrinsics=intrinsics))
    assert "\n" not in str(err.value)
    assert not list(store.shard_ids())


def test_unorganised_cloud_is_refused_per_frame(tmp_path: Path) -> None:
    flat = [f.reshape(1, -1) for f in depth_metres(2)]
    rec = write_recording(tmp_path / "flat.bag", flat, transport="points", intrinsics=K)
    store = small_store(tmp_path / "s.zarr")
    with pytest.raises(DepthkitError, match=r"flat\.bag: .*not organised \(height 1"):
        ingest_recording(store, rec, IngestOptions(bad_frames="fail", intrinsics=Intrinsics(*K)))
    assert not list(store.shard_ids())


def _lens_cloud(k1: float, h: int = SRC_H, w: int = SRC_W) -> tuple[np.ndarray, np.ndarray, Intrinsics]:
    """(h, w, 3) optical points of a camera with radial distortion `k1` (one point per raw
    pixel on the ray the driver's undistortion gives it, as Kinect-style drivers publish),
    with their depth; the camera's own intrinsics."""
    k = Intrinsics(0.8 * w, 0.8 * w, (w - 1) / 2, (h - 1) / 2)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    xd, yd = (u - k.cx) / k.fx, (v - k.cy) / k.fy
    xu, yu = xd.copy(), yd.copy()
    for _ in range(60):  # x_d = x_u (1 + k1 r_u^2), inverted by fixed-point iteration
        r2 = xu**2 + yu**2
        xu, yu = xd / (1 + k1 * r2), yd / (1 + k1 * r2)
    z = 1.5 + 0.5 * (u / w) + 0.2 * np.sin(v / 9)
    return np.stack([xu * z, yu * z, z], axis=-1).astype(np.float32), z.astype(np.float32), k


@pytest.mark.parametrize("k1", [-0.1, 0.3])  # barrel and pincushion
def test_a_distorted_lens_cloud_fits_and_keeps_its_depth(tmp_path: Path, k1: float) -> None:
    """Lens distortion moves the points off a pinhole grid by a few pixels, far inside the fit's
    limit (10 % of the side, RMS): such a cloud is accepted, its depth stored as it is."""
    xyz, z, k = _lens_cloud(k1)
    fit = fit_cloud(xyz[..., 0], xyz[..., 1], xyz[..., 2])
    assert isinstance(fit, CloudFit) and fit.axes == "optical"
    assert 0.1 < fit.residual_px < 0.03 * SRC_W  # off the pinhole grid, yet well inside the limit
    assert fit.intrinsics.fx == pytest.approx(k.fx, rel=0.15) and fit.intrinsics.cx == pytest.approx(k.cx, abs=0.5)
    rec = _write_points(tmp_path / "lens.bag", [xyz, xyz])
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, rec)
    shard = store.shard(result.shard_id)
    assert result.n_frames == 2 and shard.extra["cloud_axes"] == "optical"
    want, valid = expected_depth(z)
    got = shard.read(["depth", "valid"])
    np.testing.assert_array_equal(got["valid"][0], valid)
    np.testing.assert_allclose(got["depth"][0] / 1000.0, want, atol=0.0006)
