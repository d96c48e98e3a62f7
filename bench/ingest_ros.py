"""ROS bag ingest speed beside its two stages alone, on one generated recording.

Writes an 848x480 16UC1 realsense-ros style ROS1 bag (synthetic room: surfaces, stereo
noise, holes, thin rods), then prints frames/s of:
  (a) rosbags reading and deserializing every depth message, nothing else;
  (b) the store writing the same frames, already at store size, nothing else;
  ingest: `depthkit.ingest.ros.ingest_recording` end to end (hashing, decoding, fitting to
      270x480, writing), with its ratio to the slower of (a) and (b). Target: >= 0.8.

Usage: python bench/ingest_ros.py [--frames 600] [--unique 60]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from depthkit.geometry import Intrinsics, fit_depth
from depthkit.ingest.ros import ingest_recording, write_recording
from depthkit.store import ShardWriter, Source, create_store
from depthkit.synthetic import synthetic_frames


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--unique", type=int, default=60, help="distinct synthetic frames, cycled")
    args = ap.parse_args()
    n, h, w = args.frames, 480, 848
    tmp = Path(tempfile.mkdtemp(prefix="depthkit-bench-ros-"))
    try:
        fx = w / (2 * np.tan(np.radians(87) / 2))
        scenes = synthetic_frames(min(args.unique, n), h, w, seed=7)
        unique = [np.round(f.depth_m * 1000).astype(np.uint16) for f in scenes]
        depth = [unique[i % len(unique)] for i in range(n)]
        t = time.perf_counter()
        bag = write_recording(tmp / "bench.bag", depth, intrinsics=(fx, fx, (w - 1) / 2, (h - 1) / 2))
        size_mb = bag.stat().st_size / 1e6
        print(f"{n} frames {w}x{h} 16UC1, ROS1 bag of {size_mb:.0f} MB written in {time.perf_counter() - t:.1f} s")

        # (a) rosbags read + deserialize
        t = time.perf_counter()
        count = 0
        with AnyReader([bag]) as reader:
            conns = [c for c in reader.connections if c.topic == "/camera/depth/image_rect_raw"]
            for conn, _, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                count += int(msg.height > 0)  # type: ignore[attr-defined]
        t_read = time.perf_counter() - t
        assert count == n

        # (b) store writing alone, frames already at store size
        store = create_store(tmp / "write.zarr")
        hw = (store.meta.height, store.meta.width)
        fitted = [fit_depth(u, hw).astype(np.float32) * np.float32(0.001) for u in unique]
        t = time.perf_counter()
        with ShardWriter(
            store,
            "bench",
            source=Source("ros", "bench", "0" * 64),
            sequence="bench",
            intrinsics=Intrinsics.from_fov(hw[1], hw[0], 87),
        ) as writer:
            for i in range(n):
                writer.append(fitted[i % len(fitted)], timestamp_ns=i)
            writer.commit()
        t_write = time.perf_counter() - t

        # ingest, end to end
        store = create_store(tmp / "ingest.zarr")
        t = time.perf_counter()
        result = ingest_recording(store, bag)
        t_ingest = time.perf_counter() - t
        assert result.n_frames == n

        fps_read, fps_write, fps_ingest = n / t_read, n / t_write, n / t_ingest
        slower = min(fps_read, fps_write)
        print(f"(a) rosbags read+deserialize : {fps_read:8.0f} frames/s")
        print(f"(b) store write (270x480)    : {fps_write:8.0f} frames/s")
        print(
            f"    ingest end to end        : {fps_ingest:8.0f} frames/s "
            f"= {fps_ingest / slower:.2f}x the slower stage (target >= 0.80)"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
