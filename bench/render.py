"""Depth + instance-id rendering speed at 480x270 in a dense world.

depthkit's renderer (merged per-tile meshes with id vertex colours, flat shading, one
single-sampled pass, tiles out of range or view hidden) against a plain pyrender
segmentation render of the same frames: one node per object, ``RenderFlags.SEG`` with a
node -> colour map, pyrender's default framebuffer. Both give depth and ids from one pass
and are timed in the same run on the same poses, in alternating rounds (best round kept),
and their ids are compared.

Usage: python bench/render.py [--frames 200] [--rounds 3] [--preset dense]
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from depthkit.geometry import Intrinsics
from depthkit.sim.poses import sample_poses
from depthkit.sim.render import GL_FROM_CV, Renderer, id_colors, import_pyrender
from depthkit.sim.world import World, generate_world, preset_config
from depthkit.vehicle.camera import camera_intrinsics

W, H, MAX_DEPTH = 480, 270, 10.0


def baseline_scene(pr: Any, world: World, intr: Intrinsics) -> tuple[Any, Any, dict[Any, np.ndarray]]:
    """One pyrender node per object, as a plain segmentation setup would build it."""
    lo, hi = np.asarray(world.bounds[0]) - MAX_DEPTH - 2, np.asarray(world.bounds[1]) + MAX_DEPTH + 2
    scene = pr.Scene(bg_color=[0.0, 0.0, 0.0, 0.0])
    seg: dict[Any, np.ndarray] = {}
    for obj in world.objects:
        prims = []
        for s in obj.shapes:
            v, f = s.mesh(np.stack([lo, hi])) if s.kind == "halfspace" else s.mesh()
            prims.append(
                pr.Primitive(
                    positions=v.astype(np.float32), indices=f.astype(np.uint32), mode=pr.constants.GLTF.TRIANGLES
                )
            )
        node = scene.add(pr.Mesh(prims))
        seg[node] = (id_colors(np.array([obj.instance]))[0, :3] * 255.0).round()
    cam = pr.IntrinsicsCamera(intr.fx, intr.fy, intr.cx + 0.5, intr.cy + 0.5, znear=0.05, zfar=MAX_DEPTH)
    return scene, scene.add(cam, pose=np.eye(4)), seg


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--preset", default="dense")
    args = ap.parse_args()

    pr = import_pyrender("egl")
    intr = camera_intrinsics(W, H)
    world = generate_world(preset_config(args.preset, seed=0))
    poses = [p.matrix for p in sample_poses(world, args.frames, np.random.default_rng(0))]
    n_tris = sum(len(s.mesh(np.array([[0, 0, 0], [1, 1, 1.0]]))[1]) for o in world.objects for s in o.shapes)
    print(f"{args.preset} world: {len(world.objects)} objects, {n_tris} triangles; {len(poses)} frames {W}x{H}")

    ours = Renderer(W, H, intr, MAX_DEPTH)
    ours.load(world)
    uncut = Renderer(W, H, intr, MAX_DEPTH, cull=False)
    uncut.load(world)
    base = pr.OffscreenRenderer(W, H)
    scene, cam_node, seg = baseline_scene(pr, world, intr)

    def run_ours() -> list[np.ndarray]:
        return [ours.render(world, p)[1] for p in poses]

    def run_uncut() -> list[np.ndarray]:
        return [uncut.render(world, p)[1] for p in poses]

    def run_base() -> list[np.ndarray]:
        out = []
        for p in poses:
            scene.set_pose(cam_node, p @ GL_FROM_CV)
            color, depth = base.render(scene, flags=pr.RenderFlags.SEG, seg_node_map=seg)
            depth = np.where(depth > 0, depth, MAX_DEPTH).astype(np.float32)
            c = color.astype(np.uint16)
            out.append(c[..., 0] | (c[..., 1] << 8))
        return out

    run_ours()
    run_uncut()
    run_base()  # warm up: upload meshes, compile shaders
    best_ours = best_base = best_uncut = float("inf")
    ids_ours: list[np.ndarray] = []
    ids_base: list[np.ndarray] = []
    ids_uncut: list[np.ndarray] = []
    for _ in range(args.rounds):
        t = time.perf_counter()
        ids_ours = run_ours()
        best_ours = min(best_ours, time.perf_counter() - t)
        t = time.perf_counter()
        ids_uncut = run_uncut()
        best_uncut = min(best_uncut, time.perf_counter() - t)
        t = time.perf_counter()
        ids_base = run_base()
        best_base = min(best_base, time.perf_counter() - t)
    differ = sum(int((a != b).sum()) for a, b in zip(ids_ours, ids_base, strict=True))
    agree = 1.0 - differ / (len(poses) * W * H)
    same = all(np.array_equal(a, b) for a, b in zip(ids_ours, ids_uncut, strict=True))
    fps_ours, fps_base, fps_uncut = len(poses) / best_ours, len(poses) / best_base, len(poses) / best_uncut
    print("\ndepth + ids, one pass                     frames/s   vs baseline")
    print(f"  pyrender, one node per object (SEG)     {fps_base:8.1f}   1.00x")
    print(f"  depthkit merged tiles, no culling       {fps_uncut:8.1f}   {fps_uncut / fps_base:5.2f}x")
    print(f"  depthkit merged tiles, culled (default) {fps_ours:8.1f}   {fps_ours / fps_base:5.2f}x")
    print(
        f"\nids equal to the baseline's on {100 * agree:.4f} % of pixels ({differ} differ); "
        f"culling changes no pixel: {same}"
    )
    print(f"(best of {args.rounds} alternating rounds)")
    ours.close()
    uncut.close()
    base.delete()


if __name__ == "__main__":
    main()
