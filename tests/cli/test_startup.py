"""The command line imports heavy libraries only in the commands that need them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from depthkit.samples.ros import write_recording

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("torch", "pyrender", "trimesh", "scipy", "cv2", "matplotlib", "dask", "rerun", "h5py")


def test_importing_the_cli_imports_no_heavy_library() -> None:
    probe = f"import sys, cli.main; print(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, check=True, capture_output=True, text=True)
    assert out.stdout.split() == [], f"imported at start-up: {out.stdout.strip()}"


def test_ingest_realsense_of_a_raw_depth_bag_imports_no_heavy_library(tmp_path: Path) -> None:
    """The ingest path (the command's module, the library, one whole run) leaves them unimported:
    a small recording's ingest is not spent starting up libraries it never uses."""
    frame = np.full((48, 64), 1500, np.uint16)
    bag = write_recording(tmp_path / "one.bag", [frame], intrinsics=(40.0, 40.0, 31.5, 23.5))
    probe = (
        "import sys, runpy\n"
        "import cli.ingest_realsense, depthkit.ingest.ros\n"
        f"imported = [m for m in {HEAVY!r} if m in sys.modules]\n"
        "sys.argv = ['depthkit', 'ingest', 'realsense', sys.argv[1], sys.argv[2]]\n"
        "try:\n    runpy.run_module('cli.main', run_name='__main__')\n"
        "except SystemExit as exc:\n    assert not exc.code\n"
        f"ran = [m for m in {HEAVY!r} if m in sys.modules]\n"
        "print('imports:', *imported, '| run:', *ran)"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe, str(tmp_path / "s.zarr"), str(bag)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "s.zarr").is_dir()  # the run ingested the bag
    assert out.stdout.strip().splitlines()[-1] == "imports: | run:"
