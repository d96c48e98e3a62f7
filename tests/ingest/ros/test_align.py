"""Colour registered into the depth frame: a board seen by two cameras of known calibration."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from depthkit.errors import DepthkitError
from depthkit.geometry import Intrinsics, fit_intrinsics
from depthkit.ingest.ros import IngestOptions, ingest_recording
from depthkit.ingest.ros.align import ColorAligner, Extrinsics, chain_transform
from depthkit.samples.ros import write_recording
from depthkit.samples.ros_messages import quaternion
from depthkit.store import Store, create_store
from tests.conftest import REAL_BAG, needs_real_bag

STORE_HW = (90, 160)
DEPTH_HW, DEPTH_K = (180, 320), (200.0, 200.0, 159.5, 89.5)  # ~77 deg wide
COLOR_HW, COLOR_K = (360, 640), (560.0, 560.0, 319.5, 179.5)  # ~59 deg wide
BOARD_Z, WALL_Z = 2.0, 3.0
BOARD = (-0.45, 0.25, -0.30, 0.20)  # x0, x1, y0, y1 in the depth camera's frame at BOARD_Z
RED, BLUE = (220, 30, 30), (20, 40, 200)


def _rotation(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    a, b = np.radians(yaw_deg), np.radians(pitch_deg)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    return ry @ rx


# a D435-like colour camera: 15 mm to the side, slightly turned
R_DC, T_DC = _rotation(0.8, -0.5), np.array([0.015, 0.0004, 0.0006])


def _hits(origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Whether each ray (in the depth camera's frame) meets the board before the wall."""
    s = (BOARD_Z - origin[2]) / dirs[..., 2]
    x, y = origin[0] + s * dirs[..., 0], origin[1] + s * dirs[..., 1]
    x0, x1, y0, y1 = BOARD
    return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)


def _rays(hw: tuple[int, int], k: tuple[float, float, float, float]) -> np.ndarray:
    v, u = np.mgrid[0 : hw[0], 0 : hw[1]].astype(np.float64)
    return np.stack([(u - k[2]) / k[0], (v - k[3]) / k[1], np.ones_like(u)], axis=-1)


def scene() -> tuple[np.ndarray, np.ndarray]:
    """(depth in mm from the depth camera, RGB from the colour camera) of the board before the wall."""
    board = _hits(np.zeros(3), _rays(DEPTH_HW, DEPTH_K))
    depth = np.where(board, BOARD_Z * 1000, WALL_Z * 1000).astype(np.uint16)
    # colour rays into the depth frame: p_d = R^T (p_c - t)
    dirs = _rays(COLOR_HW, COLOR_K) @ R_DC  # rows: R^T d
    origin = -R_DC.T @ T_DC
    rgb = np.where(_hits(origin, dirs)[..., None], np.array(RED, np.uint8), np.array(BLUE, np.uint8))
    return depth, rgb.astype(np.uint8)


def _write(path: Path, layout: str, **kw: object) -> Path:
    depth, rgb = scene()
    return write_recording(
        path,
        [depth] * 3,
        layout=layout,  # type: ignore[arg-type]
        intrinsics=DEPTH_K,
        color=[rgb] * 3,
        color_intrinsics=COLOR_K,
        **kw,  # type: ignore[arg-type]
    )


def _store(tmp: Path) -> Store:
    return create_store(tmp / "s.zarr", height=STORE_HW[0], width=STORE_HW[1], max_depth_m=10.0)


def _grow(mask: np.ndarray, r: int) -> np.ndarray:
    """`mask` dilated by `r` pixels (8-neighbourhood)."""
    out = mask.copy()
    for _ in range(r):
        p = np.pad(out, 1)
        out = np.zeros_like(out)
        for dy in (0, 1, 2):
            for dx in (0, 1, 2):
                out |= p[dy : dy + mask.shape[0], dx : dx + mask.shape[1]]
    return out


def _edge_offset(store: Store, shard_id: str) -> int:
    """How far (in pixels) the red board in stored colour lies from the board in stored depth, at most."""
    got = store.shard(shard_id).read(["depth", "color"])
    board_depth = (got["depth"][0] > 0) & (got["depth"][0] < 2500)
    red = (got["color"][0][..., 0] > 128) & (got["color"][0][..., 2] < 128)
    assert board_depth.any() and red.any()
    wrong = board_depth ^ red
    for r in range(max(STORE_HW)):
        band = _grow(board_depth, r) & _grow(~board_depth, r)  # within r pixels of the depth edge
        if not (wrong & ~band).any():
            return r
    return max(STORE_HW)


ALIGN_CASES = [
    ("driver", "ros1", "tf_static"),
    ("realsense", "ros1", "realsense"),
    ("driver", "sqlite3", "tf_static"),
    ("realsense", "mcap-ros1", "realsense"),
]


@pytest.mark.parametrize(("layout", "storage", "source"), ALIGN_CASES)
def test_aligned_colour_edge_lands_on_depth_edge(tmp_path: Path, layout: str, storage: str, source: str) -> None:
    name = {"ros1": "rec.bag", "mcap-ros1": "rec.mcap"}.get(storage, "rec")
    rec = _write(tmp_path / name, layout, depth_to_color=(R_DC, T_DC), storage=storage)
    store = _store(tmp_path)
    result = ingest_recording(store, rec)
    assert "colour aligned to depth" in result.message
    shard = store.shard(result.shard_id)
    assert shard.extra["color_aligned"] is True and shard.attrs["extrinsics"]["from"] == source
    np.testing.assert_allclose(shard.attrs["extrinsics"]["depth_to_color"]["rotation"], R_DC, atol=1e-6)
    np.testing.assert_allclose(shard.attrs["extrinsics"]["depth_to_color"]["translation"], T_DC, atol=1e-6)
    assert shard.attrs["color_intrinsics"] == shard.attrs["intrinsics"]
    assert _edge_offset(store, result.shard_id) <= 1


def test_without_alignment_colour_is_fitted_by_its_own_size(tmp_path: Path) -> None:
    rec = _write(tmp_path / "a.bag", "driver", depth_to_color=(R_DC, T_DC))
    store = _store(tmp_path)
    result = ingest_recording(store, rec, IngestOptions(align_color=False))
    shard = store.shard(result.shard_id)
    assert shard.extra["color_aligned"] is False
    want = fit_intrinsics(Intrinsics(*COLOR_K), COLOR_HW, STORE_HW)
    assert shard.attrs["color_intrinsics"] == pytest.approx(want.to_dict())
    assert _edge_offset(store, result.shard_id) > 3  # what alignment is for: the narrower colour view


def test_align_color_without_extrinsics_names_what_is_missing(tmp_path: Path) -> None:
    rec = _write(tmp_path / "a.bag", "driver")
    store = _store(tmp_path)
    result = ingest_recording(store, rec)  # default: no extrinsics, no alignment, intrinsics still stored
    assert store.shard(result.shard_id).extra["color_aligned"] is False
    assert "extrinsics" not in store.shard(result.shard_id).attrs
    with pytest.raises(DepthkitError, match=r"a\.bag: --align-color needs depth-to-colour extrinsics"):
        ingest_recording(_store(tmp_path / "2"), rec, IngestOptions(align_color=True))


def test_aligned_depth_to_color_is_said_in_the_summary(tmp_path: Path) -> None:
    depth, rgb = scene()
    rec = write_recording(
        tmp_path / "aligned.bag",
        [depth] * 2,
        intrinsics=DEPTH_K,
        color=[rgb[::2, ::2].copy()] * 2,
        depth_topic="/camera/aligned_depth_to_color/image_raw",
    )
    store = _store(tmp_path)
    result = ingest_recording(store, rec)
    assert "depth is in the colour camera's frame: aligned_depth_to_color" in result.message
    assert store.shard(result.shard_id).extra["depth_frame"] == "color"


def test_tf_chain_and_quaternions_round_trip() -> None:
    ext = Extrinsics.from_quaternion(*quaternion(R_DC), T_DC)
    np.testing.assert_allclose(ext.rotation, R_DC, atol=1e-12)
    edges = {"a": ("root", ext), "b": ("root", Extrinsics.identity())}
    got = chain_transform(edges, "a", "b")
    assert got is not None
    np.testing.assert_allclose(got.rotation, R_DC, atol=1e-12)
    assert chain_transform(edges, "a", "elsewhere") is None


def test_aligner_leaves_pixels_without_depth_black() -> None:
    k = Intrinsics(50.0, 50.0, 15.5, 9.5)
    aligner = ColorAligner(k, (20, 32), k, Extrinsics.identity())
    depth = np.full((20, 32), 2.0, np.float32)
    depth[5, 7] = 0.0
    color = np.full((20, 32, 3), 200, np.uint8)
    out = aligner(depth, color)
    assert (out[5, 7] == 0).all() and (out[6, 7] == 200).all()


@needs_real_bag
def test_real_recorder_bag_extrinsics(tmp_path: Path) -> None:
    store = create_store(tmp_path / "s.zarr")
    result = ingest_recording(store, REAL_BAG)
    ext = store.shard(result.shard_id).attrs["extrinsics"]
    assert ext["from"] == "realsense"
    rot = np.asarray(ext["depth_to_color"]["rotation"])
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-6)
    np.testing.assert_allclose(ext["depth_to_color"]["translation"], [0.01431, 0.00060, 0.00061], atol=1e-5)


def test_ros2_recorder_extrinsics_payload() -> None:
    """librealsense's ROS2 writer stores rs2_extrinsics as text: rotation column-major, then translation."""
    from depthkit.ingest.ros.plan import _rs_extrinsics
    from depthkit.samples.ros_messages import typestore_for

    col_major = ",".join(f"{v:.9f}" for v in R_DC.T.ravel())
    text = f"rotation={col_major};translation={','.join(f'{v:.9f}' for v in T_DC)}"
    msg = typestore_for(2).types["std_msgs/msg/String"](data=text)
    ext = _rs_extrinsics(msg, "std_msgs/msg/String")
    np.testing.assert_allclose(ext.rotation, R_DC, atol=1e-8)
    np.testing.assert_allclose(ext.translation, T_DC, atol=1e-8)
