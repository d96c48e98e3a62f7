"""Episode shards as `episodes collect` lays them out, written without flying or rendering."""

from __future__ import annotations

from typing import Any

import numpy as np

from depthkit.geometry import Intrinsics
from depthkit.store import ShardWriter, Source, Store
from depthkit.store import format as fmt

__all__ = ["write_episodes"]


def write_episodes(
    store: Store,
    world: int,
    lengths: list[int],
    *,
    horizon: int,
    rng: np.random.Generator,
    world_config: dict[str, Any] | None = None,
) -> None:
    """One world's shard of episodes of the given lengths; every episode but the second ends in a crash.
    `world_config` (a `WorldConfig.to_dict()`) is kept as `episodes collect` keeps it, for pictures."""
    h, w = store.meta.height, store.meta.width
    with ShardWriter(
        store,
        f"world{world}",
        source=Source("sim", f"test://episodes/{world}", f"{world:064x}"),
        sequence=f"world{world}",
        intrinsics=Intrinsics(w / 2.4, w / 2.4, w / 2, h / 2),
        root=fmt.EPISODES,
        extra={
            "config": {"collect": {"timing": {"horizon": horizon, "v_max": 2.0}}}
            | ({"world": world_config} if world_config else {})
        },
    ) as writer:
        for e, n in enumerate(lengths):
            for k in range(n):
                writer.append(
                    rng.uniform(0.5, 9.0, (h, w)).astype(np.float32),
                    timestamp_ns=k,
                    step={
                        "state": rng.normal(size=6).astype(np.float32),
                        "action": rng.normal(size=4).astype(np.float32),
                        "reference": rng.normal(size=4).astype(np.float32),
                        "collided": np.bool_(k == n - 1 and e != 1),
                        "episode": np.int32(e),
                        "step": np.int32(k),
                        "position": rng.normal(size=3).astype(np.float32),
                        "yaw": np.float32(rng.uniform(-3, 3)),
                    },
                )
        ends = ["timeout" if e == 1 else "collision" for e in range(len(lengths))]
        writer.set_extra(episodes={"lengths": lengths, "ends": ends})  # as `episodes collect` keeps them
        writer.commit()
