from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("DEPTHKIT_QUIET", "1")

SHARED = Path(__file__).resolve().parents[1].parent / "shared"  # absent in a clone elsewhere
FIXTURES = SHARED / "fixtures"
REAL_BAG = FIXTURES / "realsense" / "single_depth_color_640x480.bag"
# tests that read the real recording skip with this reason where ../shared/ is not there
needs_real_bag = pytest.mark.skipif(not REAL_BAG.exists(), reason=f"real sample recording {REAL_BAG} is absent")


def tree_digest(root: Path) -> str:
    """Hash of every file's path and bytes under `root`: equal digests, unchanged store."""
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
