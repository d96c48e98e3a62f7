from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from cli.main import app

runner = CliRunner()


def one_line_error(result, needle: str) -> None:  # type: ignore[no-untyped-def]
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 2 and len(lines) == 1 and needle in lines[0] and "Traceback" not in result.output


def test_impossible_episode_parameters_write_nothing(tmp_path: Path) -> None:
    store = tmp_path / "ep.zarr"
    one_line_error(runner.invoke(app, ["episodes", "collect", str(store), "--preset", "jungle"]), "unknown preset")
    one_line_error(runner.invoke(app, ["episodes", "collect", str(store), "--horizon", "0"]), "horizon")
    one_line_error(runner.invoke(app, ["episodes", "collect", str(store), "--v-max", "-1"]), "v-max")
    one_line_error(runner.invoke(app, ["episodes", "collect", str(store), "--radius", "0"]), "radius")
    assert not store.exists()


def test_build_and_eval_refuse_what_is_missing(tmp_path: Path) -> None:
    runner.invoke(app, ["init", str(tmp_path / "s.zarr")])
    one_line_error(runner.invoke(app, ["episodes", "build", str(tmp_path / "s.zarr")]), "no episodes")
    one_line_error(runner.invoke(app, ["episodes", "build", str(tmp_path / "s.zarr"), "--pad", "zeros"]), "padding")
    one_line_error(runner.invoke(app, ["eval", "nav", "--cpn", str(tmp_path / "none.pt")]), "no such checkpoint")
    one_line_error(runner.invoke(app, ["eval", "nav", "--cpn", "oracle", "--preset", "swamp"]), "--preset")
