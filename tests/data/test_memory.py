"""A process reading a store keeps a flat resident size (`depthkit.memory`)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from depthkit.memory import keep_heap_flat
from depthkit.store import create_store
from tests.data.conftest import add_sequence

ROOT = Path(__file__).resolve().parents[2]

# walks every stored block once, as an epoch does, and prints the growth of its resident
# size between the second block and the last (MB); "loose" leaves glibc's threshold free
CHILD = """
import sys
import numpy as np
import depthkit.memory
if sys.argv[2] == "loose":
    depthkit.memory._done = False
from depthkit.data import StoreDataset

def rss():
    return int(open("/proc/self/statm").read().split()[1]) * 4096 / 1e6

ds = StoreDataset(sys.argv[1], split=None)
sizes = []
for start in range(0, len(ds), 64):
    batch = ds.gather(np.arange(start, min(start + 64, len(ds))))
    sizes.append(rss())
print(sizes[-1] - sizes[1])
"""


@pytest.fixture(scope="module")
def walk_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("mem") / "m.zarr"
    store = create_store(path, height=270, width=480)
    for i in range(5):
        add_sequence(store, f"seq{i}", 128, seed=i)
    return path


def _growth(store: Path, mode: str) -> float:
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(store), mode], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return float(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator only")
def test_reading_a_store_does_not_grow_the_process(walk_store: Path) -> None:
    if not keep_heap_flat():
        pytest.skip("not glibc, or MALLOC_MMAP_THRESHOLD_ set: the threshold is not ours to pin")
    pinned, loose = _growth(walk_store, "pinned"), _growth(walk_store, "loose")
    assert pinned < 60, pinned  # 640 frames of 270x480 read
    assert loose > pinned + 80, (loose, pinned)  # what the pin prevents (150-450 MB here)
