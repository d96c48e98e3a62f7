"""Start-up time of the ``depthkit`` command beside the interpreter alone and an import of torch.

Prints the median wall time of N fresh processes for each of:
  baseline  ``python -c pass`` (the interpreter's own start-up) and ``python -c "import torch"``
  ``depthkit --help``, ``depthkit info STORE`` (a small store with one shard), ``import cli.main``
  ``depthkit ingest realsense`` of a one-frame bag (``--replace``, so every run writes its
  shard) and of the real fixture recording where it is present
Target: ``--help`` and ``info`` under 0.5 s; no command imports torch before it needs it; a
small recording's ingest is start-up (imports) and little else.

Usage: python bench/startup.py [--runs 7]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REAL_BAG = ROOT.parent / "shared" / "fixtures" / "realsense" / "single_depth_color_640x480.bag"
HEAVY = ("torch", "pyrender", "trimesh", "scipy", "matplotlib", "dask", "rerun", "cv2", "h5py", "PIL")


def _median_s(cmd: list[str], runs: int) -> float:
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="depthkit-bench-startup-"))
    try:
        from depthkit.ingest.ros import ingest_recording
        from depthkit.samples.ros import write_recording
        from depthkit.store import create_store

        store = create_store(tmp / "s.zarr", height=27, width=48)
        frames = [np.full((48, 64), 1500, np.uint16)] * 2
        ingest_recording(store, write_recording(tmp / "r.bag", frames, intrinsics=(40.0, 40.0, 31.5, 23.5)))
        one = write_recording(tmp / "one.bag", frames[:1], intrinsics=(40.0, 40.0, 31.5, 23.5))
        py = sys.executable
        ingest = [py, "-m", "cli.main", "ingest", "realsense", "--replace", str(tmp / "i.zarr")]
        cases = [
            ("baseline: python -c pass", [py, "-c", "pass"]),
            ("baseline: import torch", [py, "-c", "import torch"]),
            ("depthkit --help", [py, "-m", "cli.main", "--help"]),
            ("depthkit info STORE", [py, "-m", "cli.main", "info", str(tmp / "s.zarr")]),
            ("import cli.main", [py, "-c", "import cli.main"]),
            ("ingest realsense 1-frame bag", [*ingest, str(one)]),
        ]
        if REAL_BAG.exists():
            cases.append(("ingest realsense real bag", [*ingest, str(REAL_BAG)]))
        for name, cmd in cases:
            _median_s(cmd, 1)  # warm the file cache
            print(f"{name:28s} {_median_s(cmd, args.runs):6.2f} s  (median of {args.runs})")
        probe = f"import sys, cli.main; print(sorted(m for m in {HEAVY!r} if m in sys.modules))"
        heavy = subprocess.run([py, "-c", probe], cwd=ROOT, check=True, capture_output=True, text=True).stdout.strip()
        print(f"heavy modules imported by cli.main: {heavy}  (target: [])")
        # the whole command run in one process: what an ingest of a raw-depth bag imported by its end
        run = (
            "import sys, runpy; sys.argv = ['depthkit', *sys.argv[1:]]\n"
            "try:\n    runpy.run_module('cli.main', run_name='__main__')\nexcept SystemExit:\n    pass\n"
            f"print(sorted(m for m in {HEAVY!r} if m in sys.modules), file=sys.stderr)"
        )
        cmd = [py, "-c", run, *ingest[3:], str(one)]
        out = subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True)
        print(f"heavy modules imported by ingest realsense: {out.stderr.strip().splitlines()[-1]}  (target: [])")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
