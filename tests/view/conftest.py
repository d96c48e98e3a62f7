from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from depthkit.geometry import Intrinsics
from depthkit.store import ShardWriter, Source, create_store
from depthkit.store.store import Store

pytest.importorskip("rerun", reason="depthkit view needs the extra depthkit[view] (rerun-sdk)")
pytest.importorskip("datafusion", reason="reading .rrd files back needs datafusion (rerun-sdk's dataframe API)")

H, W = 36, 48


def add_shard(store: Store, name: str, n: int, *, color: bool, t0: int = 0) -> None:
    """Frame f: depth (1 + f/100) m, a thin 2x30 rod (id 1, 60 px) and a 10x10 box (id 2)."""
    with ShardWriter(
        store,
        name,
        source=Source("realsense" if color else "sim", f"test://{name}", f"{abs(hash(name)) % 16**8:064x}"),
        sequence=name,
        intrinsics=Intrinsics(40.0, 41.0, 23.5, 17.5),
        with_color=color,
    ) as wr:
        for f in range(n):
            depth = np.full((H, W), 1.0 + 0.01 * f, np.float32)
            depth[0, 0] = 0.0  # invalid
            inst = np.zeros((H, W), np.uint16)
            inst[2:32, 5:7] = 1
            inst[10:20, 20:30] = 2
            rgb = np.zeros((H, W, 3), np.uint8)
            rgb[..., 0] = f
            rgb[..., 1] = 200
            wr.append(depth, timestamp_ns=t0 + f * 50_000_000, instances=inst, color=rgb if color else None)
            wr.add_object(f, 1, pixels=60, width_m=0.02, thin=True, label="rod")
            wr.add_object(f, 2, pixels=100, width_m=1.0, thin=False, label="box")
        wr.commit()


@pytest.fixture
def view_store_path(tmp_path: Path) -> Path:
    store = create_store(tmp_path / "s.zarr", height=H, width=W)
    add_shard(store, "cam", 70, color=True, t0=1_700_000_000_000_000_000)
    add_shard(store, "sim", 5, color=False)
    return tmp_path / "s.zarr"
