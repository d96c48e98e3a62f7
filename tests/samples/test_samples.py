"""`depthkit.samples` is for building inputs: the readers never load it, and it loads its writers lazily."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import depthkit.samples
from depthkit.samples import frames, nyu, ros

ROOT = Path(__file__).resolve().parents[2]


def _loaded_after(code: str) -> list[str]:
    probe = f"import sys; {code}; print(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, check=True, capture_output=True, text=True)
    return out.stdout.split()


def test_the_readers_do_not_import_samples() -> None:
    readers = "import depthkit.ingest.ros, depthkit.ingest.nyu, depthkit.ingest.sim, depthkit.store, depthkit.data"
    loaded = _loaded_after(readers)
    assert "depthkit.ingest.ros.reader" in loaded
    assert [m for m in loaded if m.startswith("depthkit.samples")] == []


def test_importing_the_package_loads_no_writer() -> None:
    loaded = _loaded_after("import depthkit.samples")
    heavy = ("cv2", "rosbags", "h5py", "depthkit.samples.ros", "depthkit.samples.nyu")
    assert [m for m in heavy if m in loaded] == []


def test_package_names_are_the_modules_own() -> None:
    assert depthkit.samples.synthetic_frames is frames.synthetic_frames
    assert depthkit.samples.SyntheticFrame is frames.SyntheticFrame
    assert depthkit.samples.write_recording is ros.write_recording
    assert depthkit.samples.write_demo_recording is ros.write_demo_recording
    assert depthkit.samples.write_demo_mat is nyu.write_demo_mat
    assert sorted(depthkit.samples.__all__) == sorted(
        ["SyntheticFrame", "synthetic_frames", "write_demo_mat", "write_demo_recording", "write_recording"]
    )
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        _ = depthkit.samples.nothing
