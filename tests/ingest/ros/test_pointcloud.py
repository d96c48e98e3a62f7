"""Organised PointCloud2 clouds as the depth source."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from depthkit.errors import DepthkitError
from depthkit.geometry import Intrinsics
from depthkit.ingest.ros import IngestOptions, ingest_recording
from depthkit.ingest.ros.pointcloud import cloud_intrinsics, cloud_xyz
from depthkit.samples.ros import write_recording
from depthkit.samples.ros_messages import pointcloud_msg, typestore_for
from tests.ingest.ros.helpers import PERIOD, START, K, depth_metres, expected_depth, expected_intrinsics, small_store


def _clouds_of(n: int) -> list[np.ndarray]:
    frames = depth_metres(n)
    for f in frames:
        f[30, 5:9] = np.nan  # no return: NaN, as drivers publish it
    return frames


@pytest.mark.parametrize("storage", ["ros1", "sqlite3"])
@pytest.mark.parametrize("camera_info", [True, False])
def test_organised_cloud_ingests_its_depth(tmp_path: Path, storage: str, camera_info: bool) -> None:
    frames = _clouds_of(3)
    rec = write_recording(
        tmp_path / ("cloud.bag" if storage == "ros1" else "cloud_ros2"),
        frames,
        transport="points",
        storage=storage,
        intrinsics=K,
        camera_info=camera_info,  # type: ignore[arg-type]
    )
    store = small_store(tmp_path / "s.zarr")
    result = ingest_recording(store, rec)
    shard = store.shard(result.shard_id)
    assert shard.extra["depth_transport"] == "pointcloud2" and shard.extra["depth_topic"].endswith("/depth/points")
    assert shard.extra["depth_units_m"] is None and shard.extra["depth_encoding"] == "pointcloud2"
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


def test_fitted_intrinsics_match_the_camera() -> None:
    ts = typestore_for(1)
    msg = pointcloud_msg(ts, 1, START, depth_metres(1)[0], K)
    x, y, z = cloud_xyz(msg)
    k = cloud_intrinsics(x, y, z)
    assert k is not None
    np.testing.assert_allclose([k.fx, k.fy, k.cx, k.cy], K, rtol=1e-4)
    assert cloud_intrinsics(x[:1], y[:1], z[:1]) is None


def test_unorganised_cloud_is_refused_per_frame(tmp_path: Path) -> None:
    flat = [f.reshape(1, -1) for f in depth_metres(2)]
    rec = write_recording(tmp_path / "flat.bag", flat, transport="points", intrinsics=K)
    store = small_store(tmp_path / "s.zarr")
    with pytest.raises(DepthkitError, match=r"flat\.bag: .*not organised \(height 1"):
        ingest_recording(store, rec, IngestOptions(bad_frames="fail", intrinsics=Intrinsics(*K)))
    assert not list(store.shard_ids())
