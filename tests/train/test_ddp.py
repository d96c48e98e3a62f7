from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from depthkit.models.checkpoint import load_checkpoint

SCRIPT = """
import sys
import torch
from depthkit.train import SeVAEConfig, train_sevae

if __name__ == "__main__":
    torch.set_num_threads(1)
    train_sevae(SeVAEConfig(store=sys.argv[1], out=sys.argv[2], epochs=1, batch=4, workers=0), say=print)
"""


def test_two_processes_under_torchrun_with_gloo(tiny_store: Path, tmp_path: Path) -> None:
    script = tmp_path / "ddp_train.py"
    script.write_text(SCRIPT)
    out = tmp_path / "run"
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(root), "DEPTHKIT_QUIET": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            "2",
            str(script),
            str(tiny_store),
            str(out),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert proc.stdout.count("training seVAE") == 1  # only rank 0 speaks
    assert "2 process(es)" in proc.stdout
    state = load_checkpoint(out / "last.pt")
    assert state["epoch"] == 1
    row = state["metrics"][0]
    assert round(row["frames_per_s"] * row["seconds"]) == 16  # both ranks' frames: the whole train side
