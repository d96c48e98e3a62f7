from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr

from depthkit.geometry import Intrinsics
from depthkit.store import ShardWriter, Source, create_store
from depthkit.store.blocks import fast_layout, read_block, read_encoded_block, write_block


def test_encoded_blocks_decode_each_frame(tmp_path: Path) -> None:
    store = create_store(tmp_path / "s.zarr", height=30, width=40)
    rng = np.random.default_rng(0)
    with ShardWriter(
        store, "a", source=Source("sim", "t", "ab" * 32), sequence="a", intrinsics=Intrinsics(30, 30, 20, 15)
    ) as w:
        for f in range(70):  # a full block and a partial one
            depth = rng.uniform(0.5, 8.0, (30, 40)).astype(np.float32)
            depth[f % 30, :] = 0.0
            inst = np.zeros((30, 40), np.uint16)
            inst[:, f % 40] = 1 + f % 3
            w.append(depth, timestamp_ns=f, instances=inst)
        w.commit()
    shard = store.shard("a")
    whole = shard.read(["depth", "valid", "instances"])
    for block, (lo, hi) in enumerate(((0, 64), (64, 70))):
        enc = shard.read_encoded_block(["depth", "valid", "instances"], block)
        for name, eb in enc.items():
            assert fast_layout(shard.array(name)) and len(eb) == hi - lo
            out = np.empty(eb.frame_shape, eb.dtype)
            for j in range(hi - lo):
                np.testing.assert_array_equal(eb.decode(j, out), whole[name][lo + j])
            np.testing.assert_array_equal(eb.decode_all(), whole[name][lo:hi])
            with pytest.raises(IndexError):
                eb.decode(hi - lo)
    assert shard.read_encoded_block(["depth"], 0)["depth"].nbytes < whole["depth"][:64].nbytes


def test_foreign_layouts_fall_back_to_zarr(tmp_path: Path) -> None:
    frames = np.arange(5 * 6 * 7, dtype=np.uint16).reshape(5, 6, 7)
    plain = zarr.create_array(
        str(tmp_path / "plain.zarr"),
        shape=frames.shape,
        chunks=(1, 6, 7),
        shards=(4, 6, 7),
        dtype="uint16",
        compressors=zarr.codecs.GzipCodec(),
        fill_value=0,
    )
    write_block(plain, 0, frames[:4])
    write_block(plain, 1, frames[4:])
    assert not fast_layout(plain)
    np.testing.assert_array_equal(read_block(plain, 1), frames[4:])
    eb = read_encoded_block(plain, 0)
    np.testing.assert_array_equal(eb.decode(3), frames[3])
    with pytest.raises(IndexError):
        read_encoded_block(plain, 2)
