"""The command line imports heavy libraries only in the commands that need them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("torch", "pyrender", "trimesh", "scipy", "cv2")


def test_importing_the_cli_imports_no_heavy_library() -> None:
    probe = f"import sys, cli.main; print(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, check=True, capture_output=True, text=True)
    assert out.stdout.split() == [], f"imported at start-up: {out.stdout.strip()}"
