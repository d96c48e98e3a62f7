"""ROS bag ingest speed beside its two stages alone, on one generated recording.

Writes an 848x480 16UC1 realsense-ros style ROS1 bag (synthetic room: surfaces, stereo
noise, holes, thin rods), then prints frames/s of:
  (a) rosbags reading and deserializing every depth message, nothing else;
  (b) the store writing the same frames, already at store size, nothing else;
  ingest: `depthkit.ingest.ros.ingest_recording` end to end (hashing, decoding, fitting to
      270x480, writing), with its ratio to the slower of (a) and (b). Target: >= 0.8.

Memory (`--memory`): peak resident memory of a whole ingest (a child process each) of a
640x480 depth (raw 16UC1) + colour (JPEG) recording of 500 and of 5,000 frames.
Memory must not grow with the recording: target, the larger within 1.2x of the smaller.

Aligned colour (`--aligned`): the same three figures for a 1280x720 16UC1 depth + 1920x1080
rgb8 colour recording with camera_info and /tf_static, ingested with colour registered into
the depth frame (`--align-color`); (a) reads and deserializes depth and colour, (b) writes
depth and colour at store size; (c), for reference, hashes the recording (sha256, the
source identity, computed beside decoding and writing).

`--storage mcap` writes the same frames as a ROS2 bag with MCAP storage (realsense-ros 4.x)
instead: (a) is then rosbags reading the MCAP, and the ingest reads it chunk by chunk
(`depthkit.ingest.ros.mcap_chunks`, which leaves a damaged chunk out instead of stopping).

Usage: python bench/ingest_ros.py [--frames 600] [--unique 60] [--storage ros1|mcap] [--memory [--sizes 500,5000]]
       python bench/ingest_ros.py --aligned 120 [--unique 10]
       (--rounds N: interleaved timing rounds, medians printed; default 3)
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from depthkit.geometry import fit_depth
from depthkit.ingest.ros import ingest_recording
from depthkit.samples.frames import synthetic_frames
from depthkit.samples.ros import write_recording
from depthkit.store import ShardWriter, Source, create_store
from depthkit.store.ids import file_sha256
from depthkit.vehicle.camera import HFOV_DEG, camera_intrinsics


def _vga_colour_bag(path: Path, n: int, unique: int) -> Path:
    """A realsense-ros style ROS1 bag: VGA raw 16UC1 depth + JPEG colour, `unique` scenes cycled."""
    from rosbags.rosbag1 import Writer as Writer1

    from depthkit.samples import ros_messages as enc

    h, w = 480, 640
    fx = w / (2 * np.tan(np.radians(HFOV_DEG) / 2))
    ts = enc.typestore_for(1)
    scenes = synthetic_frames(unique, h, w, seed=7)
    depth = [np.round(f.depth_m * 1000).astype(np.uint16) for f in scenes]
    colour = [
        enc.encode_compressed_color(np.stack([np.clip(255 - f.depth_m * 25, 0, 255).astype(np.uint8)] * 3, -1))
        for f in scenes
    ]
    image, compressed, info_t = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo"
    start, period = 1_700_000_000_000_000_000, round(1e9 / 30)
    with Writer1(path) as bag:
        info = bag.add_connection("/camera/depth/camera_info", info_t, typestore=ts)
        msg = enc.camera_info_msg(ts, 1, start, w, h, (fx, fx, (w - 1) / 2, (h - 1) / 2))
        bag.write(info, start, bytes(ts.serialize_ros1(msg, info_t)))
        dconn = bag.add_connection("/camera/depth/image_rect_raw", image, typestore=ts)
        cconn = bag.add_connection("/camera/color/image_raw/compressed", compressed, typestore=ts)
        for i in range(n):
            t = start + (i + 1) * period
            dmsg = enc.image_msg(ts, 1, t, depth[i % unique], "16UC1")
            bag.write(dconn, t, bytes(ts.serialize_ros1(dmsg, image)))
            cmsg = enc.compressed_msg(ts, 1, t, *colour[i % unique])
            bag.write(cconn, t, bytes(ts.serialize_ros1(cmsg, compressed)))
    return path


def _rss_child(bag: Path) -> None:
    """Ingest `bag` into a fresh store; print frames, seconds and peak RSS (MB) as one line."""
    import resource

    tmp = Path(tempfile.mkdtemp(prefix="depthkit-bench-rss-"))
    try:
        t = time.perf_counter()
        result = ingest_recording(create_store(tmp / "s.zarr"), bag)
        dt = time.perf_counter() - t
        print(result.n_frames, dt, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def memory(sizes: list[int], unique: int) -> None:
    import subprocess
    import sys

    tmp = Path(tempfile.mkdtemp(prefix="depthkit-bench-mem-"))
    try:
        peaks = []
        for n in sizes:
            bag = _vga_colour_bag(tmp / f"vga_{n}.bag", n, unique)
            out = subprocess.run(
                [sys.executable, __file__, "--rss-child", str(bag)], check=True, capture_output=True, text=True
            ).stdout.split()
            frames, seconds, peak = int(out[0]), float(out[1]), float(out[2])
            peaks.append(peak)
            size = bag.stat().st_size / 1e6
            print(
                f"{frames:6d} frames 640x480 depth+colour ({size:5.0f} MB bag): peak RSS {peak:7.0f} MB, "
                f"{frames / seconds:5.0f} frames/s"
            )
            bag.unlink()
        print(f"peak RSS {sizes[-1]} / {sizes[0]} frames: {peaks[-1] / peaks[0]:.2f}x (target <= 1.20)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _read_all(bag: Path, topics: tuple[str, ...], expect: int) -> float:
    """Seconds for rosbags to read and deserialize every message of `topics` (names, or their
    ends: ``depth/image_rect_raw`` matches any camera namespace)."""
    t = time.perf_counter()
    count = 0
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if any(c.topic.endswith(name) for name in topics)]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            count += int(msg.height > 0)  # type: ignore[attr-defined]
    assert count == expect
    return time.perf_counter() - t


def _write_all(path: Path, fitted: list[np.ndarray], colour: list[np.ndarray] | None, n: int) -> float:
    """Seconds for the store to write `n` frames (cycled from `fitted`, already at store size)."""
    store = create_store(path)
    hw = (store.meta.height, store.meta.width)
    t = time.perf_counter()
    with ShardWriter(
        store,
        "bench",
        source=Source("ros", "bench", "0" * 64),
        sequence="bench",
        intrinsics=camera_intrinsics(hw[1], hw[0]),
        with_color=colour is not None,
    ) as writer:
        for i in range(n):
            writer.append(
                fitted[i % len(fitted)], timestamp_ns=i, color=None if colour is None else colour[i % len(colour)]
            )
        writer.commit()
    return time.perf_counter() - t


def aligned(n: int, unique: int, rounds: int) -> None:
    """Throughput of a 720p depth + 1080p colour ingest with colour aligned to depth."""
    import cv2

    from depthkit.ingest.ros import IngestOptions

    (h, w), (ch, cw) = (720, 1280), (1080, 1920)
    fx, cfx = w / (2 * np.tan(np.radians(HFOV_DEG) / 2)), cw / (2 * np.tan(np.radians(69) / 2))
    tmp = Path(tempfile.mkdtemp(prefix="depthkit-bench-ros-aligned-"))
    try:
        scenes = synthetic_frames(min(unique, n), h, w, seed=7)
        depth_u = [np.round(f.depth_m * 1000).astype(np.uint16) for f in scenes]
        colour_u = []
        for f in scenes:
            shade = cv2.resize(np.clip(255 - f.depth_m * 25, 0, 255).astype(np.uint8), (cw, ch))
            colour_u.append(np.stack([shade, shade // 2 + 60, 255 - shade], axis=-1))
        t = time.perf_counter()
        bag = write_recording(
            tmp / "aligned.bag",
            [depth_u[i % len(depth_u)] for i in range(n)],
            intrinsics=(fx, fx, (w - 1) / 2, (h - 1) / 2),
            color=[colour_u[i % len(colour_u)] for i in range(n)],
            color_intrinsics=(cfx, cfx, (cw - 1) / 2, (ch - 1) / 2),
            depth_to_color=(np.eye(3), np.array([0.015, 0.0, 0.0])),
        )
        size_mb = bag.stat().st_size / 1e6
        print(
            f"{n} frames {w}x{h} 16UC1 + {cw}x{ch} rgb8, ROS1 bag of {size_mb:.0f} MB "
            f"written in {time.perf_counter() - t:.1f} s"
        )

        store = create_store(tmp / "write.zarr")
        hw = (store.meta.height, store.meta.width)
        fitted = [fit_depth(u, hw).astype(np.float32) * np.float32(0.001) for u in depth_u]
        small = [np.ascontiguousarray(cv2.resize(c, (hw[1], hw[0]), interpolation=cv2.INTER_NEAREST)) for c in colour_u]
        times: dict[str, list[float]] = {"read": [], "write": [], "hash": [], "ingest": []}
        for r in range(rounds):  # interleaved, so that a slow spell of the machine touches every stage
            times["read"].append(_read_all(bag, ("depth/image_rect_raw", "color/image_raw"), 2 * n))
            times["write"].append(_write_all(tmp / f"write{r}.zarr", fitted, small, n))
            t = time.perf_counter()
            file_sha256(bag)
            times["hash"].append(time.perf_counter() - t)
            store = create_store(tmp / f"ingest{r}.zarr")
            t = time.perf_counter()
            result = ingest_recording(store, bag, IngestOptions(align_color=True))
            times["ingest"].append(time.perf_counter() - t)
            assert result.n_frames == n and store.shard(result.shard_id).extra["color_aligned"]
        t_read, t_write, t_hash, t_ingest = (float(np.median(v)) for v in times.values())

        fps_read, fps_write, fps_ingest = n / t_read, n / t_write, n / t_ingest
        slower = min(fps_read, fps_write)
        print(f"(a) rosbags read+deserialize depth+colour : {fps_read:8.0f} frames/s")
        print(f"(b) store write depth+colour (270x480)    : {fps_write:8.0f} frames/s")
        print(f"(c) sha256 of the recording               : {n / t_hash:8.0f} frames/s")
        print(
            f"    ingest --align-color end to end       : {fps_ingest:8.0f} frames/s "
            f"= {fps_ingest / slower:.2f}x the slower stage (target >= 0.80), "
            f"{fps_ingest * t_hash / n:.2f}x the sha256 alone"
        )
        print(f"    (medians of {rounds} interleaved rounds)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--unique", type=int, default=60, help="distinct synthetic frames, cycled")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved timing rounds; medians are printed")
    ap.add_argument("--storage", default="ros1", choices=["ros1", "mcap"], help="ROS1 bag or ROS2 bag with MCAP")
    ap.add_argument("--memory", action="store_true", help="peak RSS for two recording lengths instead")
    ap.add_argument("--sizes", default="500,5000", help="recording lengths for --memory")
    ap.add_argument("--rss-child", type=Path, help=argparse.SUPPRESS)
    ap.add_argument(
        "--aligned", type=int, metavar="FRAMES", help="720p depth + 1080p colour with --align-color instead"
    )
    args = ap.parse_args()
    if args.aligned:
        return aligned(args.aligned, min(args.unique, 10), args.rounds)
    if args.rss_child:
        return _rss_child(args.rss_child)
    if args.memory:
        return memory([int(v) for v in args.sizes.split(",")], args.unique)
    n, h, w = args.frames, 480, 848
    tmp = Path(tempfile.mkdtemp(prefix="depthkit-bench-ros-"))
    try:
        fx = w / (2 * np.tan(np.radians(HFOV_DEG) / 2))
        scenes = synthetic_frames(min(args.unique, n), h, w, seed=7)
        unique = [np.round(f.depth_m * 1000).astype(np.uint16) for f in scenes]
        depth = [unique[i % len(unique)] for i in range(n)]
        t = time.perf_counter()
        name = "bench.bag" if args.storage == "ros1" else "bench"
        bag = write_recording(tmp / name, depth, storage=args.storage, intrinsics=(fx, fx, (w - 1) / 2, (h - 1) / 2))
        size_mb = sum(f.stat().st_size for f in ([bag] if bag.is_file() else bag.iterdir())) / 1e6
        kind = "ROS1 bag" if args.storage == "ros1" else "ROS2 bag (MCAP)"
        print(f"{n} frames {w}x{h} 16UC1, {kind} of {size_mb:.0f} MB written in {time.perf_counter() - t:.1f} s")

        store = create_store(tmp / "fit.zarr")
        hw = (store.meta.height, store.meta.width)
        fitted = [fit_depth(u, hw).astype(np.float32) * np.float32(0.001) for u in unique]
        times: dict[str, list[float]] = {"read": [], "write": [], "ingest": []}
        for r in range(args.rounds):  # interleaved, so that a slow spell of the machine touches every stage
            times["read"].append(_read_all(bag, ("depth/image_rect_raw",), n))  # (a)
            times["write"].append(_write_all(tmp / f"write{r}.zarr", fitted, None, n))  # (b)
            store = create_store(tmp / f"ingest{r}.zarr")
            t = time.perf_counter()
            result = ingest_recording(store, bag)
            times["ingest"].append(time.perf_counter() - t)
            assert result.n_frames == n
        t_read, t_write, t_ingest = (float(np.median(v)) for v in times.values())

        fps_read, fps_write, fps_ingest = n / t_read, n / t_write, n / t_ingest
        slower = min(fps_read, fps_write)
        print(f"(a) rosbags read+deserialize : {fps_read:8.0f} frames/s")
        print(f"(b) store write (270x480)    : {fps_write:8.0f} frames/s")
        print(
            f"    ingest end to end        : {fps_ingest:8.0f} frames/s "
            f"= {fps_ingest / slower:.2f}x the slower stage (target >= 0.80)"
        )
        print(f"    (medians of {args.rounds} interleaved rounds)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
