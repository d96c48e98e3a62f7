"""Episode and flight pictures: their size and what their PNG metadata says they are."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from depthkit.episodes.plot import plot_episode, save_flight_picture
from depthkit.sim.world import WorldConfig, generate_world
from depthkit.store import create_store, open_store
from tests.episodes.helpers import write_episodes

SMALL_WORLD = WorldConfig(preset="sparse", seed=1, section_length_m=8.0, section_width_m=8.0, ground=False)


def test_episode_picture_has_axes_in_metres_frames_and_its_title(tmp_path: Path) -> None:
    store = create_store(tmp_path / "ep.zarr", height=36, width=64)
    write_episodes(store, 0, [5, 4], horizon=3, rng=np.random.default_rng(0), world_config=SMALL_WORLD.to_dict())
    out = plot_episode(open_store(tmp_path / "ep.zarr"), tmp_path / "episode.png", episode=1, frames=3)
    with Image.open(out) as im:
        width, height = im.size
        text = dict(im.text)
    assert width == 900 and 530 <= height <= 950
    assert text["Title"] == "world0 episode 1: 4 steps, timeout"
    assert "3 camera frames" in text["Description"] and "metres" in text["Description"]


def test_flight_picture_is_the_course_with_its_title(tmp_path: Path) -> None:
    world = generate_world(SMALL_WORLD)
    x1 = float(world.bounds[1][0])
    trajectory = np.c_[np.linspace(0.0, x1 / 2, 20), np.zeros(20), np.full(20, 1.5)]
    title = "oracle, sparse course, run 0: collision"
    out = save_flight_picture(
        tmp_path / "flight.png",
        world,
        trajectory,
        [x1 / 2, 0.0, 1.5],
        title=title,
        height_m=1.5,
        section_length_m=8.0,
    )
    with Image.open(out) as im:
        assert im.size[0] == 1500 and 270 <= im.size[1] <= 850
        assert im.text["Title"] == title and "sections of 8 m" in im.text["Description"]
