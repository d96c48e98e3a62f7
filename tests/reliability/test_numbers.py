"""Numbers a hostile user would type: nan, inf, 1e308, -1, 2**66 and reversed ranges.

Every numeric option is finite and within its range before anything is written: exit code
2, one line naming the option, no traceback, every store (and every path a command would
create) as it was. The walk over every registered command holds new float options to it.
"""

from __future__ import annotations

import inspect
import shutil
import typing
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any, get_args, get_origin

import numpy as np
import pytest
import typer
from typer.main import get_command
from typer.testing import CliRunner

from cli.common import Bounds
from cli.main import app
from depthkit.data import make_split
from depthkit.episodes.collect import CollectConfig, collect_episodes
from depthkit.episodes.errors import EpisodeError
from depthkit.errors import DepthkitError
from depthkit.label.weights import WeightConfig
from depthkit.store import ShardWriter, Source, create_store, open_store
from depthkit.store import format as fmt
from depthkit.train.cpn import CPNTrainConfig
from depthkit.vehicle.dynamics import Timing
from tests.conftest import tree_digest
from tests.label.helpers import synthetic_store
from tests.reliability.helpers import error_line, sevae_checkpoint

runner = CliRunner()
BIG = "99999999999999999999"  # beyond every int64

# (arguments after the command, with STORE, NEW (a path that must stay absent) and CKPT
# filled in; the fragment the one-line error must hold)
CASES: dict[str, tuple[list[str], str]] = {
    "init --max-depth nan": (["init", "NEW", "--max-depth", "nan"], "--max-depth"),
    "init --depth-unit nan": (["init", "NEW", "--depth-unit", "nan"], "--depth-unit"),
    "init --depth-unit inf": (["init", "NEW", "--depth-unit", "inf"], "--depth-unit"),
    "init --depth-unit 1e308": (["init", "NEW", "--depth-unit", "1e308"], "--depth-unit"),
    "init --height 2**66": (["init", "NEW", "--height", BIG], "--height"),
    "init --height 1e20": (["init", "NEW", "--height", "1e20"], "--height"),
    "init --width 0": (["init", "NEW", "--width", "0"], "--width"),
    "export --w-const nan": (["export", "STORE", "NEW", "--w-const", "nan"], "--w-const"),
    "export --w-const inf": (["export", "STORE", "NEW", "--w-const", "inf"], "--w-const"),
    "export --nu-min nan": (["export", "STORE", "NEW", "--nu-min", "nan"], "--nu-min"),
    "export --nu-min inf": (["export", "STORE", "NEW", "--nu-min", "inf"], "--nu-min"),
    "train sevae --lr inf": (["train", "sevae", "STORE", "--out", "NEW", "--lr", "inf"], "--lr"),
    "train sevae --lr nan": (["train", "sevae", "STORE", "--out", "NEW", "--lr", "nan"], "--lr"),
    "train sevae --lr -1": (["train", "sevae", "STORE", "--out", "NEW", "--lr", "-1"], "--lr"),
    "train cpn --lr inf": (["train", "cpn", "STORE", "--out", "NEW", "--blind", "--lr", "inf"], "--lr"),
    "collect --v-max 1e308": (["episodes", "collect", "NEW", "--v-max", "1e308"], "--v-max"),
    "collect --v-max nan": (["episodes", "collect", "NEW", "--v-max", "nan"], "--v-max"),
    "collect --heading nan": (["episodes", "collect", "NEW", "--heading", "nan"], "--heading"),
    "collect --timeout nan": (["episodes", "collect", "NEW", "--timeout", "nan"], "--timeout"),
    "collect --timeout inf": (["episodes", "collect", "NEW", "--timeout", "inf"], "--timeout"),
    "collect --explore 2": (["episodes", "collect", "NEW", "--planner", "oracle", "--explore", "2"], "--explore"),
    "collect into a store --v-max 1e308": (["episodes", "collect", "STORE", "--v-max", "1e308"], "--v-max"),
    "episodes build --seed -1": (["episodes", "build", "STORE", "--seed", "-1"], "--seed"),
    "episodes build --balance nan": (["episodes", "build", "STORE", "--balance", "nan"], "--balance"),
    "ingest sim --workers 2**66": (["ingest", "sim", "NEW", "--workers", BIG], "--workers"),
    "ingest sim --seed -1": (["ingest", "sim", "NEW", "--seed", "-1"], "--seed"),
    "encode --workers 2**66": (["encode", "STORE", "--checkpoint", "CKPT", "--workers", BIG], "--workers"),
    "label auto --max-width-m inf": (["label", "auto", "STORE", "--max-width-m", "inf"], "--max-width-m"),
    "split --val nan": (["split", "STORE", "--val", "nan", "--name", "other"], "--val"),
    "check --workers 2**66": (["check", "STORE", "--deep", "--workers", BIG], "--workers"),
    "eval nav --speed inf": (["eval", "nav", "--cpn", "oracle", "--speed", "inf", "--out", "NEW"], "--speed"),
    "view --frames -1:3": (["view", "STORE", "--out", "NEW", "--frames", "-1:3"], "--frames"),
    "view --frames 5:2": (["view", "STORE", "--out", "NEW", "--frames", "5:2"], "--frames"),
}


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 270x480 store with one labelled shard and a split: every command above can open it."""
    path = tmp_path_factory.mktemp("numbers") / "s.zarr"
    synthetic_store(path, "rec", n=3)
    make_split(open_store(path, "a"), name="default", val=0.5, seed=0)
    return path


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return sevae_checkpoint(tmp_path_factory.mktemp("ckpt") / "sevae.pt", size="270x480", weights_size=(270, 480))


def _fill(args: list[str], store: Path, new: Path, ckpt: Path) -> list[str]:
    return [{"STORE": str(store), "NEW": str(new), "CKPT": str(ckpt)}.get(a, a) for a in args]


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_number_is_one_line_before_anything_is_written(
    tmp_path: Path, template: Path, checkpoint: Path, name: str
) -> None:
    args, fragment = CASES[name]
    store = tmp_path / "s.zarr"
    shutil.copytree(template, store)
    new = tmp_path / "new"
    before = tree_digest(store)
    line = error_line(runner.invoke(app, _fill(args, store, new, checkpoint)))
    assert fragment in line, line
    assert tree_digest(store) == before
    assert not new.exists()
    assert not open_store(store).stale_staging()


def _commands(typer_app: typer.Typer, prefix: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    for info in typer_app.registered_commands:
        assert info.name and info.callback
        yield (*prefix, info.name), info.callback
    for group in typer_app.registered_groups:
        assert group.name and group.typer_instance
        yield from _commands(group.typer_instance, (*prefix, group.name))


def _is_float(annotation: Any) -> bool:
    if get_origin(annotation) is Annotated:
        annotation = get_args(annotation)[0]
    return float in (annotation, *get_args(annotation))


def _float_options() -> list[tuple[tuple[str, ...], str]]:
    found = []
    for path, callback in _commands(app):
        hints = typing.get_type_hints(inspect.unwrap(callback), include_extras=True)
        for name, annotation in hints.items():
            if name != "return" and _is_float(annotation):
                found.append((path, name))
    return found


FLOAT_OPTIONS = _float_options()
COMMANDS = get_command(app)


def test_the_walk_finds_the_float_options() -> None:
    assert len(FLOAT_OPTIONS) >= 20 and (("train", "sevae"), "lr") in FLOAT_OPTIONS


def test_every_numeric_option_declares_its_range() -> None:
    """`Bounds` in its ``Annotated[...]`` (or typer's own min=/max=): a new option must say it."""
    unbounded = []
    for path, callback in _commands(app):
        hints = typing.get_type_hints(inspect.unwrap(callback), include_extras=True)
        for name, annotation in hints.items():
            base, *meta = get_args(annotation) if get_origin(annotation) is Annotated else (annotation,)
            if not {int, float} & {base, *get_args(base)} or bool in (base, *get_args(base)):
                continue
            ranged = any(isinstance(m, Bounds) or getattr(m, "min", None) is not None for m in meta)
            if not ranged:
                unbounded.append(f"{' '.join(path)} {name}")
    assert not unbounded, unbounded


@pytest.mark.parametrize(("path", "name"), FLOAT_OPTIONS, ids=lambda v: v if isinstance(v, str) else " ".join(v))
def test_every_float_option_refuses_nan(tmp_path: Path, path: tuple[str, ...], name: str) -> None:
    """Refused by `add_command`'s check, before the command's body runs: dummies serve for
    the other required parameters, and nothing appears where they point."""
    command: Any = COMMANDS
    for part in path:
        command = command.commands[part]
    args = list(path)
    opt = ""
    for param in command.params:
        if param.name == name:
            opt = next(o for o in param.opts if o.startswith("--"))
        elif param.required:
            dummy = str(tmp_path / "x")
            args += [dummy] if param.param_type_name == "argument" else [param.opts[0], dummy]
    line = error_line(runner.invoke(app, [*args, opt, "nan"]))
    assert opt in line and "finite" in line, line
    assert not (tmp_path / "x").exists()


# -- episodes: a real collection, viewed and checked --------------------------------------
@pytest.fixture(scope="module")
def episode_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("episodes") / "ep.zarr"
    store = create_store(path, height=27, width=48)
    collect_episodes(store, CollectConfig(preset="sparse", episodes=2, episodes_per_world=2, timeout_s=1.0, seed=1))
    return path


@pytest.mark.parametrize(
    ("option", "value"),
    [("--episodes", "-1"), ("--episodes", "3:1"), ("--episodes", "99"), ("--frames", "-1:3"), ("--frames", "5:2")],
)
def test_view_refuses_negative_reversed_and_absent_episodes(
    episode_store: Path, tmp_path: Path, option: str, value: str
) -> None:
    before = tree_digest(episode_store)
    extra = [option, value] if option == "--episodes" else ["--episodes", "all", option, value]
    line = error_line(runner.invoke(app, ["view", str(episode_store), "--out", str(tmp_path / "v.rrd"), *extra]))
    assert option in line, line
    assert tree_digest(episode_store) == before and not (tmp_path / "v.rrd").exists()


def test_collect_refuses_episodes_whose_state_leaves_the_numbers(tmp_path: Path) -> None:
    """A Python caller gets past the CLI's ranges: the collector itself commits nothing non-finite."""
    store = create_store(tmp_path / "ep.zarr", height=27, width=48)
    cfg = CollectConfig(preset="sparse", episodes=1, episodes_per_world=1, timeout_s=1.0, timing=Timing(v_max=1e308))
    with pytest.raises(EpisodeError, match="NaN or inf"), np.errstate(all="ignore"):
        collect_episodes(store, cfg)
    assert open_store(store.path).shard_ids(fmt.EPISODES) == [] and not open_store(store.path).stale_staging()


def test_check_deep_flags_non_finite_episode_states(tmp_path: Path) -> None:
    store = create_store(tmp_path / "ep.zarr", height=27, width=48)
    source = Source("sim", "depthkit:episodes/bad", "0" * 64)
    intrinsics = CollectConfig().intrinsics(48, 27)
    with ShardWriter(store, "bad", source=source, sequence="bad", intrinsics=intrinsics, root=fmt.EPISODES) as w:
        for k in range(2):
            state = np.array([1.0, np.nan if k else 0.0, 0.0, 0.0], np.float32)
            w.append(np.zeros((27, 48), np.float32), timestamp_ns=k, step={"state": state, "step": np.int32(k)})
        w.commit()
    shallow = runner.invoke(app, ["check", str(store.path)])
    deep = runner.invoke(app, ["check", str(store.path), "--deep"])
    assert shallow.exit_code == 0, shallow.output
    assert deep.exit_code == 1 and "state holds 1 NaN or inf values" in deep.output, deep.output


# -- the library refuses what the CLI refuses ---------------------------------------------
@pytest.mark.parametrize(
    "make",
    [
        lambda t: create_store(t / "s.zarr", max_depth_m=float("nan")),
        lambda t: create_store(t / "s.zarr", depth_unit_m=float("inf")),
        lambda t: create_store(t / "s.zarr", height=10**20),
        lambda t: WeightConfig(w_const=float("nan")),
        lambda t: WeightConfig(nu_min=float("inf")),
        lambda t: CollectConfig(timeout_s=float("nan")),
        lambda t: CollectConfig(heading_deg=float("nan")),
        lambda t: Timing(v_max=float("inf")),
        lambda t: CPNTrainConfig(store="s", datapoints="d", vae=None, out=str(t / "run"), lr=float("inf")),
    ],
    ids=[
        "max depth nan",
        "depth unit inf",
        "height 1e20",
        "w_const nan",
        "nu_min inf",
        "timeout nan",
        "heading nan",
        "v_max inf",
        "cpn lr inf",
    ],
)
def test_library_refuses_non_finite_configs(tmp_path: Path, make: Callable[[Path], object]) -> None:
    with pytest.raises(DepthkitError):
        make(tmp_path)
    assert not (tmp_path / "s.zarr").exists()
