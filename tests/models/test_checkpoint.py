from __future__ import annotations

import io
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from depthkit.errors import InputError
from depthkit.models.checkpoint import MAX_PICKLE_BYTES, load_checkpoint, save_checkpoint
from depthkit.models.cpn import CPN, CPNConfig
from depthkit.models.load import checkpoint_kind, load_cpn


def test_round_trip_and_kinds(tmp_path: Path) -> None:
    state = {"epoch": 3, "model": {"w": torch.arange(4.0)}, "metrics": [{"loss": 1.5}]}
    path = save_checkpoint(tmp_path / "a" / "last.pt", state)
    got = load_checkpoint(path)
    assert got["epoch"] == 3 and torch.equal(got["model"]["w"], torch.arange(4.0))
    assert got["format"] == "depthkit.sevae-checkpoint"
    assert [p.name for p in path.parent.iterdir()] == ["last.pt"]  # no temporary left behind
    with pytest.raises(InputError, match="not a depthkit cpn checkpoint"):
        load_checkpoint(path, kind="cpn")
    other = save_checkpoint(tmp_path / "c.pt", state, kind="cpn")
    assert load_checkpoint(other, kind="cpn")["epoch"] == 3


class Payload:
    """An arbitrary class: unpickling it would run code, so weights_only loading refuses."""


def test_rejects_pickled_objects_and_garbage(tmp_path: Path) -> None:
    torch.save({"format": "depthkit.sevae-checkpoint", "obj": Payload()}, tmp_path / "evil.pt")
    with pytest.raises(InputError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "evil.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(InputError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")


# -- declared sizes before anything is inflated (issue 30.8) ----------------------------------
def _peak_rss_above_start(run: Callable[[], object]) -> int:
    """Bytes the resident set grew to above where it was while `run` ran (Linux VmHWM)."""
    clear = Path("/proc/self/clear_refs")
    try:
        clear.write_text("5")  # resets the high-water mark to the current resident set
    except OSError:
        pytest.skip("resetting the peak resident set needs /proc/self/clear_refs")
    start = _status("VmRSS")
    run()
    return _status("VmHWM") - start


def _status(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) * 1024
    raise AssertionError(field)


def deflated(state: dict[str, object], path: Path) -> Path:
    """`state` as torch.save writes it, every member then deflated (zeros shrink 1000x)."""
    buf = io.BytesIO()
    torch.save(state, buf)
    with zipfile.ZipFile(buf) as src, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as out:
        for info in src.infolist():
            out.writestr(info.filename, src.read(info.filename))
    return path


def inflating_cpn(path: Path, pad_mb: int = 64) -> Path:
    """A CPN checkpoint whose weights carry `pad_mb` MB of zeros more than a CPN has: 64 KB on disk."""
    model = CPN(CPNConfig()).state_dict() | {"pad": torch.zeros(pad_mb << 18)}
    state = {"format": "depthkit.cpn-checkpoint", "version": 1, "epoch": 0, "model_config": CPNConfig().to_dict()}
    return deflated(state | {"model": model}, path)


def pickle_bomb(path: Path, size: int = MAX_PICKLE_BYTES + 1) -> Path:
    """A zip shaped like a checkpoint whose data.pkl inflates to `size` bytes of zeros."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as out:
        out.writestr("archive/version", "3\n")
        with out.open("archive/data.pkl", "w", force_zip64=True) as member:
            block = bytes(1 << 20)
            for lo in range(0, size, len(block)):
                member.write(block[: size - lo])
    return path


def test_tensors_beyond_the_model_refused_before_inflating(tmp_path: Path) -> None:
    """64 MB of zeros in a CPN checkpoint (a CPN with Adam state is about 2 MB): refused at once."""
    path = inflating_cpn(tmp_path / "big.pt")
    assert path.stat().st_size < 1 << 20
    t0 = time.perf_counter()
    caught: list[InputError] = []

    def load() -> None:
        with pytest.raises(InputError) as info:
            load_cpn(path)
        caught.append(info.value)

    grew = _peak_rss_above_start(load)
    message = str(caught[0])
    assert message.startswith(f"{path}: checkpoint's tensors inflate to 64.3 MiB, more than the ")
    assert "the model its config describes" in message and "\n" not in message
    assert time.perf_counter() - t0 < 2.0
    assert grew < 32 << 20, f"grew {grew >> 20} MiB"
    # the same checkpoint without the padding loads (deflated members are fine)
    model = CPN(CPNConfig()).state_dict()
    state = {"format": "depthkit.cpn-checkpoint", "version": 1, "epoch": 0, "model_config": CPNConfig().to_dict()}
    loaded, _ = load_cpn(deflated(state | {"model": model}, tmp_path / "ok.pt"))
    assert torch.equal(loaded.state_dict()[next(iter(model))], next(iter(model.values())))


def test_inflating_data_pkl_refused_unread(tmp_path: Path) -> None:
    path = pickle_bomb(tmp_path / "bomb.pt")
    t0 = time.perf_counter()
    with pytest.raises(InputError, match=r"bomb.pt: not a readable checkpoint \(archive/data.pkl inflates to 64.0 MiB"):
        load_checkpoint(path)
    assert time.perf_counter() - t0 < 1.0
    assert checkpoint_kind(path) is None


def test_truncated_or_not_a_zip_is_one_line(tmp_path: Path) -> None:
    good = save_checkpoint(tmp_path / "good.pt", {"model": {"w": torch.arange(4.0)}})
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    (tmp_path / "text.pt").write_text("epoch 3\n")
    for path in (cut, tmp_path / "text.pt"):
        with pytest.raises(InputError, match=r"not a readable checkpoint \(not a zip archive, or truncated") as info:
            load_checkpoint(path)
        assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)
