"""The learning-rate schedules both trainers share."""

from __future__ import annotations

import itertools
import math

import pytest

from depthkit.errors import InputError
from depthkit.train.schedule import check_schedule, lr_at


def test_warmup_ramps_then_constant_holds() -> None:
    assert [lr_at(s, 10, 1.0, "constant", 4) for s in range(6)] == [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    assert lr_at(9, 10, 2e-4) == 2e-4


def test_cosine_falls_from_the_rate_to_zero_after_the_warmup() -> None:
    total, warmup = 102, 2
    assert lr_at(warmup, total, 1.0, "cosine", warmup) == 1.0
    assert lr_at(warmup + 50, total, 1.0, "cosine", warmup) == pytest.approx(0.5)
    assert lr_at(total, total, 1.0, "cosine", warmup) == pytest.approx(0.0)
    rates = [lr_at(s, total, 1.0, "cosine", warmup) for s in range(warmup, total)]
    assert all(a >= b for a, b in itertools.pairwise(rates)) and not math.isnan(sum(rates))


def test_bad_schedules_are_named() -> None:
    with pytest.raises(InputError, match="--lr-schedule"):
        check_schedule("linear", 0)
    with pytest.raises(InputError, match="--warmup"):
        check_schedule("cosine", -1)
