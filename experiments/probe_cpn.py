"""Does a trained scorer see an obstacle? Collision probabilities facing a wall vs open space.

Renders one frame 3 m in front of a wide wall and one in an empty world, runs each method's
scorer (seVAE + CPN, or the end-to-end CPN) and prints the probability of the straight
primitive at the last horizon step and the mean over all primitives. A check for
`experiments/table2.py` results, apart from the closed loop.

Usage: python experiments/probe_cpn.py --cpn RUN/best.pt [--vae SEVAE.pt] [--cpn E2E/best.pt ...]
"""

from __future__ import annotations

import argparse

import numpy as np

from depthkit.navigation.evaluate import Method, learned_scorer_factory
from depthkit.sim.poses import camera_matrix
from depthkit.sim.render import Renderer
from depthkit.sim.shapes import Box
from depthkit.sim.world import World, WorldConfig, WorldObject
from depthkit.vehicle.camera import camera_intrinsics
from depthkit.vehicle.primitives import PrimitiveLibrary

EYE = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
BOUNDS = ((-5.0, -20.0, 0.0), (40.0, 20.0, 6.0))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cpn", action="append", required=True, help="CPN checkpoint (repeatable)")
    ap.add_argument("--vae", action="append", default=[], help="seVAE for the CPN at the same position, or 'none'")
    args = ap.parse_args()
    vaes = args.vae + ["none"] * (len(args.cpn) - len(args.vae))
    wall = World(
        "wall",
        WorldConfig(),
        (WorldObject(1, "wall", 0.3, False, (Box((3.15, 0.0, 2.0), EYE, (0.15, 8.0, 3.0)),)),),
        BOUNDS,
    )
    empty = World("open", WorldConfig(), (), BOUNDS)
    intr = camera_intrinsics(480, 270)
    seqs = PrimitiveLibrary().sequences(1.5, 15)
    straight = int(np.argmin(np.abs(seqs[:, 0, 3]) + np.abs(seqs[:, 0, 2])))
    state = np.zeros((1, 6), np.float32)
    state[0, 0] = 1.5
    renderer = Renderer(480, 270, intr, 10.0)
    try:
        for cpn, vae in zip(args.cpn, vaes, strict=True):
            method = Method(cpn, cpn, None if vae == "none" else vae)
            make = learned_scorer_factory(method, 10.0, False, intr.fx)
            for world in (wall, empty):
                depth, _ = renderer.render(world, camera_matrix(np.array([0.0, 0.0, 1.5]), 0.0))
                p = make(lambda: (np.zeros(3), 0.0), depth)(state, seqs)
                print(
                    f"{cpn} ({'seVAE' if method.vae else 'end-to-end'}), {world.name:4s}: straight p(T) "
                    f"{p[0, straight, -1]:.3f}, mean p {p.mean():.3f}"
                )
    finally:
        renderer.close()


if __name__ == "__main__":
    main()
