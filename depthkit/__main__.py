"""``python -m depthkit``: the command line, also as ``torchrun -m depthkit train ...``."""

from __future__ import annotations

from cli.main import main

if __name__ == "__main__":
    main()
