"""examples/gpu_paper.sh at its tiny size on the CPU: every step runs and both tables print.

The full size (270x480, sized for one H100 with 16 cores) is the same script with other
counts; this checks the commands, their options and the wiring between the steps.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "examples" / "gpu_paper.sh"


def _run(work: Path, **env: str) -> subprocess.CompletedProcess[str]:
    bin_dir = str(Path(sys.executable).parent)
    full_env = os.environ | {"PATH": f"{bin_dir}:{os.environ.get('PATH', '')}", "PYTHON": sys.executable} | env
    return subprocess.run(["bash", str(SCRIPT), str(work)], env=full_env, capture_output=True, text=True, timeout=1800)


@pytest.mark.slow
def test_tiny_size_runs_every_step_and_prints_both_tables(tmp_path: Path) -> None:
    result = _run(tmp_path / "work", SIZE="tiny", JOBS="2")
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    out = result.stdout
    assert "## Table I" in out and "## Table II" in out
    table1 = out.split("## Table I", 1)[1].split("## Table II", 1)[0]
    for method in ("FFT", "sevae", "vae"):
        assert method.lower() in table1.lower(), table1
    table2 = out.split("## Table II", 1)[1]
    for method in ("seVAE-CPN", "end-to-end", "blind CPN"):
        assert method in table2, table2
    for preset in ("sparse", "medium", "dense"):
        assert preset in table2
    work = tmp_path / "work"
    for ckpt in ("sevae/last.pt", "vae/last.pt", "cpn/best.pt", "e2e/best.pt", "blind/best.pt"):
        assert (work / ckpt).is_file(), ckpt
    assert (work / "table2" / "table.md").is_file()


def test_unknown_size_is_refused_in_one_line(tmp_path: Path) -> None:
    result = _run(tmp_path / "work", SIZE="huge")
    assert result.returncode == 2
    assert result.stderr.strip() == "gpu_paper.sh: SIZE must be full or tiny, got 'huge'"
    assert not (tmp_path / "work").exists()
