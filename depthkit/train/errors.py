"""Errors of training runs."""

from __future__ import annotations

from depthkit.errors import InputError

__all__ = ["TrainingError"]


class TrainingError(InputError):
    """Training cannot go on (e.g. the loss became NaN); the last good checkpoint is kept.

    An `InputError`: the user fixes it by changing an argument (``--lr``, ``--out``,
    ``--resume``, the model inputs), and the CLI reports it as such."""
