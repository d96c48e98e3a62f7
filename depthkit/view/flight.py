"""Closed-loop flights in Rerun (`depthkit eval nav --rrd`).

Per run (``flights/<method>/<preset>/run<NNN>``): the world's obstacles (static), and on the
``decision`` timeline the vehicle, the camera posed in the world with the depth image it
saw (a point cloud among the obstacles), the whole primitive library drawn as straight
lines over the horizon and coloured by its ĉ^uac (green: 0, safe; red: the largest possible
score, certain collision at every step), the chosen primitive, and its ĉ^uac as a plot.
When the run ends: the flown path and, after a crash, the collision point.

Runs may fly in worker processes: each writes its own part file, and `merge_recordings`
joins them into the one `.rrd` asked for.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from depthkit.geometry import Intrinsics
from depthkit.outputs import output_target, replacing_file
from depthkit.sim.poses import camera_matrix
from depthkit.view.errors import ViewError
from depthkit.view.rrd import APP_ID, camera, open_recording, require_rerun
from depthkit.view.world import log_world

if TYPE_CHECKING:
    from depthkit.planning.planner import Decision, PlannerConfig
    from depthkit.sim.world import World
    from depthkit.vehicle.dynamics import RobotState

__all__ = ["FlightRecorder", "flight_entity", "merge_recordings", "part_path", "parts_folder", "score_colors"]

CHOSEN_COLOR = (40, 120, 255)
PATH_COLOR = (30, 90, 220)
CRASH_COLOR = (220, 0, 0)


def flight_entity(method: str, preset: str, run: int) -> str:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in method)
    return f"flights/{safe}/{preset}/run{run:03d}"


def score_colors(uac: np.ndarray, worst: float) -> np.ndarray:
    """RGB per primitive from ĉ^uac: green at 0 through yellow to red at `worst`."""
    x = np.clip(np.asarray(uac, np.float64) / worst, 0.0, 1.0)
    hue = ((1.0 - x) * 60).astype(np.uint8)  # OpenCV hue: 60 = green, 0 = red
    hsv = np.stack([hue, np.full_like(hue, 230), np.full_like(hue, 230)], axis=-1)[None]
    return np.asarray(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0])


class FlightRecorder:
    """`fly_course`'s decision hook that writes one run into an `.rrd` file."""

    def __init__(
        self,
        out: str | os.PathLike[str],
        entity: str,
        world: World,
        intrinsics: Intrinsics,
        width: int,
        height: int,
        *,
        action_dt: float,
        recording_id: str = "flights",
    ) -> None:
        self.rr = require_rerun()
        self.action_dt = action_dt
        self.entity = entity
        self.rec = open_recording(out, entity, recording_id=recording_id)
        self.rec.log("flights", self.rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        log_world(self.rec, f"{entity}/world", world)
        self.rec.log(f"{entity}/camera", camera(intrinsics, width, height), static=True)
        self.decisions = 0

    def __call__(self, state: RobotState, depth: np.ndarray, decision: Decision, planner: PlannerConfig) -> None:
        rr, rec, ent = self.rr, self.rec, self.entity
        library = planner.library  # the primitives the planner scored, in its order
        rec.set_time("decision", sequence=self.decisions)
        p = np.asarray(state.position, np.float64)
        yaw, elev = library.angles(state.pitch)
        heading = state.yaw + yaw
        dirs = np.stack([np.cos(elev) * np.cos(heading), np.cos(elev) * np.sin(heading), np.sin(elev)], axis=1)
        reach = planner.speed * planner.horizon * self.action_dt
        ends = p + dirs * reach
        strips = np.stack([np.broadcast_to(p, ends.shape), ends], axis=1)
        worst = float(np.exp(-planner.decay * np.arange(1, planner.horizon + 1)).sum())
        rec.log(f"{ent}/library", rr.LineStrips3D(strips, colors=score_colors(decision.uac, worst), radii=0.01))
        if decision.index >= 0:
            rec.log(f"{ent}/chosen", rr.LineStrips3D([strips[decision.index]], colors=[CHOSEN_COLOR], radii=0.04))
            rec.log(f"{ent}/chosen_uac", rr.Scalars([float(decision.uac[decision.index])]))
        else:  # a dead end: turning in place
            rec.log(f"{ent}/chosen", rr.Clear(recursive=False))
        rec.log(f"{ent}/vehicle", rr.Points3D([p], colors=[PATH_COLOR], radii=0.3))
        m = camera_matrix(p, state.yaw, state.pitch, state.roll)
        rec.log(f"{ent}/camera", rr.Transform3D(translation=m[:3, 3], mat3x3=m[:3, :3]))
        rec.log(f"{ent}/camera/depth", rr.DepthImage(np.asarray(depth, np.float32), meter=1.0))
        self.decisions += 1

    def finish(self, trajectory: np.ndarray, collision_point: Sequence[float] | None, outcome: str) -> None:
        """The flown path and the crash, then close the file."""
        rr, rec, ent = self.rr, self.rec, self.entity
        rec.log(f"{ent}/path", rr.LineStrips3D([np.asarray(trajectory)], colors=[PATH_COLOR], radii=0.05), static=True)
        if collision_point is not None:
            rec.log(
                f"{ent}/collision",
                rr.Points3D([collision_point], colors=[CRASH_COLOR], radii=0.2, labels=[outcome]),
                static=True,
            )
        rec.flush()
        rec.disconnect()

    def abort(self) -> None:
        self.rec.disconnect()


def parts_folder(out: str | os.PathLike[str]) -> Path:
    """The folder beside `out` where each run writes its part (checked and made here)."""
    require_rerun()
    out = Path(out)
    if out.suffix != ".rrd":
        raise ViewError(f"{out}: a Rerun recording must end in .rrd")
    if not out.parent.is_dir():
        raise ViewError(f"{out}: folder {out.parent} does not exist")
    output_target(out)  # a device, fifo or socket: refused before any flight
    folder = out.with_name(out.name + ".parts")
    folder.mkdir(exist_ok=True)
    return folder


def part_path(folder: Path, method: str, preset: str, run: int) -> str:
    return str(folder / (flight_entity(method, preset, run).replace("/", "-") + ".rrd"))


def merge_recordings(parts: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str]) -> Path:
    """Join the part files of one evaluation into `out` (one recording), then remove them."""
    require_rerun()
    from rerun.chunk import LazyChunkStream, RrdReader

    out = Path(out)
    if not parts:
        raise ViewError(f"{out}: no flights were recorded")
    streams = [RrdReader(str(p)).stream() for p in parts]
    merged = streams[0] if len(streams) == 1 else LazyChunkStream.merge(*streams)
    with replacing_file(out) as tmp:
        merged.write_rrd(tmp, application_id=APP_ID, recording_id="flights")
    for p in parts:
        Path(p).unlink(missing_ok=True)
    folder = Path(parts[0]).parent
    if folder.is_dir() and not any(folder.iterdir()):
        shutil.rmtree(folder, ignore_errors=True)
    return out
