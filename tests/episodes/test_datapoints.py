from __future__ import annotations

import numpy as np
import pytest

from depthkit.episodes.datapoints import balance, episode_datapoints, flip_actions, flip_state, with_flips
from depthkit.episodes.errors import EpisodeError

T = 4


def episode(r: int, collide: bool):
    states = np.arange(r * 6, dtype=np.float32).reshape(r, 6)
    actions = np.arange(r * 4, dtype=np.float32).reshape(r, 4) + 100
    collided = np.zeros(r, bool)
    if collide:
        collided[-1] = True
    return states, actions, collided


def test_collision_episode_labels_and_padding() -> None:
    s, a, c = episode(6, True)  # collision during step 5
    dp = episode_datapoints(s, a, c, horizon=T, v_max=2.0, rng=np.random.default_rng(0))
    assert dp.frame.tolist() == [0, 1, 2, 3, 4, 5]
    assert dp.labels[0].tolist() == [0, 0, 0, 0]  # steps 0..3
    assert dp.labels[2].tolist() == [0, 0, 0, 1]  # steps 2..5: collides during step 5
    assert dp.labels[4].tolist() == [0, 1, 1, 1]  # one real step left before the crash, then padding
    assert dp.padded.tolist() == [0, 0, 0, 1, 2, 3]
    np.testing.assert_array_equal(dp.actions[3, :3], a[3:6])
    np.testing.assert_array_equal(dp.actions[5], np.repeat(a[5:6], T, axis=0))  # the last action held
    np.testing.assert_array_equal(dp.state, s)
    rand = episode_datapoints(s, a, c, horizon=T, v_max=2.0, rng=np.random.default_rng(0), pad="random")
    np.testing.assert_array_equal(rand.labels, dp.labels)
    np.testing.assert_array_equal(rand.actions[3, :3], a[3:6])
    assert (rand.actions[5, 1:, 0] != a[5, 0]).all()  # random padding, not repeats
    with pytest.raises(EpisodeError, match="padding"):
        episode_datapoints(s, a, c, horizon=T, v_max=2.0, rng=np.random.default_rng(0), pad="zeros")  # type: ignore[arg-type]


def test_held_padding_leaves_no_trace_in_the_actions() -> None:
    """A sequence of held primitives, padded or not, is constant: actions alone can't tell a crash."""
    r = 12
    states = np.zeros((r, 6), np.float32)
    actions = np.tile(np.array([[1.0, 0.2, 0.0, 0.1]], np.float32), (r, 1))
    collided = np.zeros(r, bool)
    collided[-1] = True
    dp = episode_datapoints(states, actions, collided, horizon=T, v_max=2.0, rng=np.random.default_rng(0))
    assert dp.padded.max() > 0 and dp.labels.sum() > 0
    assert (np.diff(dp.actions, axis=1) == 0).all()


def test_timeout_tails_are_dropped() -> None:
    s, a, c = episode(6, False)
    dp = episode_datapoints(s, a, c, horizon=T, v_max=2.0, rng=np.random.default_rng(0))
    assert dp.frame.tolist() == [0, 1, 2] and dp.labels.sum() == 0 and dp.padded.sum() == 0


def test_balance_replicates_positives_with_fresh_padding() -> None:
    s, a, c = episode(30, True)
    held = episode_datapoints(s, a, c, horizon=T, v_max=2.0, rng=np.random.default_rng(0))
    copies = balance(held, 0.5, np.random.default_rng(1), 2.0)
    assert abs(copies.positive_ratio - 0.5) < 0.05
    extra = copies.take(np.arange(len(held), len(copies)))
    for j in range(len(extra)):  # held padding: plain copies
        np.testing.assert_array_equal(
            extra.actions[j], held.actions[int(np.flatnonzero(held.frame == extra.frame[j])[0])]
        )
    dp = episode_datapoints(s, a, c, horizon=T, v_max=2.0, rng=np.random.default_rng(0), pad="random")
    before = dp.positive_ratio
    out = balance(dp, 0.5, np.random.default_rng(1), 2.0, "random")
    assert before < 0.2 and abs(out.positive_ratio - 0.5) < 0.05
    extra = out.take(np.arange(len(dp), len(out)))
    padded = extra.padded > 0
    assert padded.any()
    j = int(np.flatnonzero(padded)[0])
    original = int(np.flatnonzero(dp.frame == extra.frame[j])[0])
    p = int(extra.padded[j])
    assert not np.array_equal(extra.actions[j, -p:], dp.actions[original, -p:])
    np.testing.assert_array_equal(extra.labels[j], dp.labels[original])


def test_flip_negates_the_mirrored_components_and_twice_is_identity() -> None:
    state = np.array([1, 2, 3, 4, 5, 6], np.float32)
    assert flip_state(state).tolist() == [1, -2, 3, -4, -5, 6]
    action = np.array([1, 2, 3, 4], np.float32)
    assert flip_actions(action).tolist() == [1, -2, 3, -4]
    np.testing.assert_array_equal(flip_state(flip_state(state)), state)
    s, a, c = episode(8, True)
    dp = episode_datapoints(s, a, c, horizon=T, v_max=2.0, rng=np.random.default_rng(0))
    both = with_flips(dp)
    assert len(both) == 2 * len(dp) and both.flipped.sum() == len(dp)
    np.testing.assert_array_equal(both.labels[len(dp) :], dp.labels)


def test_held_primitive_is_a_constant_sequence_in_the_frame_of_its_first_step() -> None:
    from depthkit.vehicle.primitives import from_reference, to_reference

    a0 = np.array([1.0, 0.5, 0.1, 0.6], np.float32)
    ref = to_reference(a0, 0.3)
    np.testing.assert_allclose(from_reference(ref, 0.3), a0, atol=1e-6)
    yaws = np.array([0.3, 0.6, 0.8, 0.85, 0.9, 0.9])
    refs = np.repeat(ref[None], 6, axis=0)
    actions = np.stack([from_reference(ref, y) for y in yaws])
    assert actions[3, 3] < a0[3]  # re-expressed per step, the steering angle shrinks
    s, _, c = episode(6, False)
    dp = episode_datapoints(
        s, actions, c, horizon=T, v_max=2.0, rng=np.random.default_rng(0), references=refs, yaws=yaws
    )
    np.testing.assert_allclose(dp.actions[0], np.repeat(a0[None], T, axis=0), atol=1e-6)


def test_alternatives_are_constant_sequences_labelled_from_their_first_hit() -> None:
    from depthkit.episodes.datapoints import alternative_datapoints
    from depthkit.vehicle.primitives import to_reference

    yaws = np.array([0.0, 1.0])
    refs = np.stack(
        [[to_reference(np.array([1.0, 0.5, 0.0, 0.2]), y), to_reference(np.array([2.0, 0, 0, 0]), y)] for y in yaws]
    )
    first = np.array([[3, 15], [0, 7]], np.int16)
    dp = alternative_datapoints(np.zeros((2, 6)), yaws, refs, first, horizon=10, episode=4, frames=np.array([7, 8]))
    assert len(dp) == 4 and dp.frame.tolist() == [7, 7, 8, 8] and (dp.episode == 4).all() and not dp.padded.any()
    np.testing.assert_allclose(dp.actions[2], np.repeat([[1.0, 0.5, 0.0, 0.2]], 10, axis=0), atol=1e-6)
    assert dp.labels.sum(axis=1).tolist() == [7, 0, 10, 3]  # 1 from the first colliding step on; clear: all 0
    assert dp.labels[0, :3].sum() == 0 and dp.labels[0, 3] == 1
    with pytest.raises(EpisodeError, match="disagree"):
        alternative_datapoints(np.zeros((2, 6)), yaws, refs, first[:1], horizon=10)


def test_build_adds_the_alternatives_of_a_store_and_the_cli_collects_them(tmp_path) -> None:
    from typer.testing import CliRunner

    from cli.main import app
    from depthkit.episodes.build import build_datapoints
    from depthkit.store import create_store, open_store

    path = tmp_path / "ep.zarr"
    create_store(path, height=36, width=64)
    args = ["episodes", "collect", str(path), "--episodes", "2", "--per-world", "2", "--timeout", "3", "--horizon", "5"]
    args += ["--alternatives", "3", "--planner", "oracle", "--heading", "30"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    store = open_store(path, mode="a")
    shard = store.shard(store.shard_ids("episodes")[0], "episodes")
    assert shard.array("alt_reference").shape == (shard.n_frames, 3, 4)
    assert shard.extra["config"]["collect"]["policy"].startswith("planner(scorer=oracle")
    with_alt = build_datapoints(store, name="a")
    without = build_datapoints(store, name="b", alternatives=False)
    assert len(with_alt) == len(without) + 3 * shard.n_frames
    with pytest.raises(EpisodeError, match="horizon of 5"):
        build_datapoints(store, name="c", horizon=8)
    assert not (path / "datapoints" / "c").exists()
