"""Names and constants of the store format: the public contract.

Other tools read stores by these names. Changing any of them needs a version bump and a
migration (see ``depthkit.store.migrate``).
"""

from __future__ import annotations

from typing import Final

__all__ = [
    "ATTRS_KEY",
    "DATAPOINTS",
    "DEFAULT_DEPTH_UNIT_M",
    "DEFAULT_HEIGHT",
    "DEFAULT_MAX_DEPTH_M",
    "DEFAULT_WIDTH",
    "DIGESTS",
    "EPISODES",
    "FORMAT",
    "FRAMES_PER_SHARD",
    "FRAME_ARRAYS",
    "LATENT_MU",
    "LATENT_MU_FLIPPED",
    "OBJECT_COLUMNS",
    "SHARDS",
    "SOURCE_KINDS",
    "SPLITS",
    "STAGING",
    "TOP_LEVEL",
    "VERSION",
]

FORMAT: Final = "depthkit.store"
VERSION: Final = 3  # 3: digests bind arrays to their place; 2: a CRC32C on every chunk ('depthkit migrate' upgrades)
ATTRS_KEY: Final = "depthkit"  # every depthkit attribute lives under this key
DIGESTS: Final = "digests"  # shard attribute: per array, one CRC32C per block (depthkit.store.digests)
SHARDS: Final = "shards"
EPISODES: Final = "episodes"  # collision-episode shards: frame arrays plus per-step state/action
DATAPOINTS: Final = "datapoints"  # named CPN datapoint sets indexing episode frames
SPLITS: Final = "splits"  # named train/val splits, attrs only (depthkit.data.splits)
STAGING: Final = ".staging"  # shards under construction; never read
TOP_LEVEL: Final = (SHARDS, EPISODES, DATAPOINTS, SPLITS, STAGING)  # every group a store may hold
SOURCE_KINDS: Final = ("realsense", "ros", "nyu", "sim")

# name -> (dtype, trailing shape beyond (n, H, W)); all frame axis first
FRAME_ARRAYS: Final[dict[str, tuple[str, tuple[int, ...]]]] = {
    "depth": ("uint16", ()),
    "valid": ("bool", ()),
    "instances": ("uint16", ()),
    "color": ("uint8", (3,)),
}
OBJECT_COLUMNS: Final[dict[str, str]] = {
    "frame": "int32",
    "instance": "uint16",
    "pixels": "int32",
    "width_m": "float32",
    "thin": "bool",
    "label": "str",
}
# optional per-shard arrays: seVAE latents μ (n_frames, J) float32 ('depthkit encode'), and
# for episode shards also μ of the mirrored frames (the CPN's flipped datapoints)
LATENT_MU: Final = "latent_mu"
LATENT_MU_FLIPPED: Final = "latent_mu_flipped"
FRAMES_PER_SHARD: Final = 64  # frames in one zarr shard (one file); writers fill whole ones

DEFAULT_HEIGHT: Final = 270
DEFAULT_WIDTH: Final = 480
DEFAULT_DEPTH_UNIT_M: Final = 0.001
DEFAULT_MAX_DEPTH_M: Final = 10.0
