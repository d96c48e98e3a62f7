from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from depthkit.label.errors import LabelError
from depthkit.label.score import ScoreConfig, match_instances, score_frame, score_store
from depthkit.store import ShardWriter, Source, create_store
from tests.label.helpers import INTR, SHA, synthetic_store

H, W = 270, 480


def scene() -> tuple[np.ndarray, np.ndarray]:
    """A wall at 5 m with: a 3 px rod at 2 m (true, proposable), a thin instance flush with the
    wall (true, but no depth edge: a miss) and a 3 px strip at 2.5 m that is no instance (a false alarm)."""
    depth = np.full((H, W), 5.0, np.float32)
    truth = np.zeros((H, W), np.int64)
    depth[40:230, 100:103] = 2.0
    truth[40:230, 100:103] = 1
    truth[40:230, 250:253] = 2  # painted on the wall: same depth, nothing to propose
    depth[40:230, 400:403] = 2.5
    return depth, truth


def test_a_found_rod_a_missed_rod_and_a_false_alarm_counted_exactly() -> None:
    depth, truth = scene()
    fs = score_frame(depth, truth, INTR.fx, ScoreConfig(), max_depth_m=10.0)
    t = fs.total
    assert (t.instances, t.found, t.proposals, t.correct) == (2, 1, 2, 1)
    assert t.precision == 0.5 and t.recall == 0.5
    assert (t.true_pixels, t.proposed_pixels, t.overlap_pixels) == (2 * 190 * 3, 2 * 190 * 3, 190 * 3)
    # both true rods and both proposals stand within 3 m or 3-6 m: the band of their median depth
    assert fs.bands[0].proposals == 2 and fs.bands[0].instances == 1 and fs.bands[1].instances == 1
    assert fs.hit.sum() == 190 * 3 and fs.miss.sum() == 190 * 3 and fs.false_alarm.sum() == 190 * 3


def test_matching_is_one_to_one_at_the_iou_threshold() -> None:
    truth = np.zeros((10, 10), np.int64)
    truth[0, :4] = 1
    prop = np.zeros((10, 10), np.int64)
    prop[0, :2] = 1  # IoU 0.5 with instance 1
    prop[0, 2:4] = 2  # IoU 0.5 too, but instance 1 is taken
    assert match_instances(truth, prop, 0.5) == {1: 1}
    assert match_instances(truth, prop, 0.51) == {}


def test_instances_below_the_pixel_floor_and_invalid_pixels_are_not_truth() -> None:
    depth, truth = scene()
    depth[40:230, 250:253] = 0.0  # the flush instance lost its depth: nothing of it to find
    t = score_frame(depth, truth, INTR.fx, ScoreConfig(), max_depth_m=10.0).total
    assert (t.instances, t.found) == (1, 1)
    small = ScoreConfig(min_pixels=1000)
    assert score_frame(*scene(), INTR.fx, small, max_depth_m=10.0).total.instances == 0


def scene_store(path: Path, n: int = 2) -> None:
    store = create_store(path)
    depth, truth = scene()
    with ShardWriter(store, "w", source=Source("sim", "test://w", SHA), sequence="w", intrinsics=INTR) as writer:
        for i in range(n):
            writer.append(depth, timestamp_ns=i, instances=truth.astype(np.uint16))
            writer.add_object(i, 1, pixels=570, width_m=0.03, thin=True, label="rod")
            writer.add_object(i, 2, pixels=570, width_m=0.03, thin=True, label="wire")
        writer.commit()


def test_store_score_adds_frames_and_hides_truth_from_the_proposer(tmp_path: Path) -> None:
    scene_store(tmp_path / "s.zarr", n=3)
    from depthkit.store import open_store

    report = score_store(open_store(tmp_path / "s.zarr"), ScoreConfig(), pictures=2)
    t = report.band_total()
    assert report.frames == 3 and (t.instances, t.found, t.proposals, t.correct) == (6, 3, 6, 3)
    assert len(report.pictures) == 2
    assert set(report.groups) == {"sim"}


def test_sensor_noise_is_seeded_and_changes_what_the_proposer_sees(tmp_path: Path) -> None:
    synthetic_store(tmp_path / "s.zarr", n=4)
    from depthkit.store import open_store

    store = open_store(tmp_path / "s.zarr")
    clean = score_store(store, ScoreConfig()).to_dict()
    noisy = score_store(store, ScoreConfig(sensor_noise=True, seed=3)).to_dict()
    again = score_store(store, ScoreConfig(sensor_noise=True, seed=3)).to_dict()
    assert noisy == again
    assert noisy["all"]["all"] != clean["all"]["all"]


def test_a_store_without_truth_is_refused(tmp_path: Path) -> None:
    synthetic_store(tmp_path / "s.zarr", n=2, kind="realsense", labels=False)
    from depthkit.store import open_store

    with pytest.raises(LabelError, match="no shard holds true thin instances"):
        score_store(open_store(tmp_path / "s.zarr"))


def png_title(path: Path) -> str:
    data = path.read_bytes()
    pos = 8
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        if kind == b"tEXt" and body.startswith(b"Title\0"):
            return body[6:].decode("latin-1")
        if kind == b"zTXt" and body.startswith(b"Title\0"):
            return zlib.decompress(body[7:]).decode("latin-1")
        pos += 12 + length
    return ""


def test_cli_table_json_and_pictures(tmp_path: Path) -> None:
    scene_store(tmp_path / "s.zarr", n=2)
    runner = CliRunner()
    out = tmp_path / "score"
    result = runner.invoke(app, ["label", "score", str(tmp_path / "s.zarr"), "--out", str(out), "--pictures", "1"])
    assert result.exit_code == 0, result.output
    assert "inst. P" in result.output and "0-3 m" in result.output
    saved = json.loads((out / "score.json").read_text())
    assert saved["all"]["all"]["instances"] == 4 and saved["all"]["all"]["found"] == 2
    pictures = sorted(out.glob("*.png"))
    assert len(pictures) == 1 and png_title(pictures[0]).startswith("proposal score: w frame")
    as_json = runner.invoke(app, ["label", "score", str(tmp_path / "s.zarr"), "--json", "--sensor-noise"])
    assert as_json.exit_code == 0, as_json.output
    assert json.loads(as_json.stdout[as_json.stdout.index("{") :])["config"]["sensor_noise"] is True


def test_cli_bad_options_are_one_line(tmp_path: Path) -> None:
    scene_store(tmp_path / "s.zarr", n=1)
    result = CliRunner().invoke(app, ["label", "score", str(tmp_path / "s.zarr"), "--iou", "1.5"])
    assert result.exit_code == 2 and "--iou" in result.output and "Traceback" not in result.output
