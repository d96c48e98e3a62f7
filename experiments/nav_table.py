"""One Table II from several `depthkit eval nav` folders (each method flown on its own).

Every method flies the same worlds from the same starts for a given seed, so evaluations run
one method at a time (e.g. while the next model trains) combine into one table.

Usage: python experiments/nav_table.py OUT EVAL_DIR [EVAL_DIR ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from depthkit.navigation.evaluate import summarize, write_table
from depthkit.sim.world import PRESETS


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path, help="folder for table.md and table.csv")
    ap.add_argument("evals", type=Path, nargs="+", help="folders written by 'depthkit eval nav'")
    args = ap.parse_args()
    rows = [json.loads(line) for d in args.evals for line in (d / "runs.jsonl").read_text().splitlines() if line]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    presets = [p for p in PRESETS if any(r["preset"] == p for r in rows)]
    args.out.mkdir(parents=True, exist_ok=True)
    write_table(args.out, summarize(rows, methods, presets), methods, presets)
    print((args.out / "table.md").read_text())


if __name__ == "__main__":
    main()
