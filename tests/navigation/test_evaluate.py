"""The success-rate interval printed beside every Table II cell."""

from __future__ import annotations

import pytest

from depthkit.navigation.evaluate import summarize, wilson_interval


@pytest.mark.parametrize(
    ("successes", "runs", "low", "high"),
    [(20, 20, 83.89, 100.0), (10, 20, 29.93, 70.07), (0, 20, 0.0, 16.11), (19, 20, 76.39, 99.11)],
)
def test_wilson_interval_matches_published_values(successes: int, runs: int, low: float, high: float) -> None:
    lo, hi = wilson_interval(successes, runs)
    assert lo == pytest.approx(low, abs=0.01) and hi == pytest.approx(high, abs=0.01)


def test_interval_narrows_with_runs_and_holds_the_rate() -> None:
    a, b = wilson_interval(6, 8), wilson_interval(15, 20)
    assert b[1] - b[0] < a[1] - a[0]
    assert b[0] < 75.0 < b[1]


def test_summarize_carries_the_interval() -> None:
    rows = [
        {
            "preset": "dense",
            "method": "m",
            "success": i < 12,
            "collision_section": None,
            "outcome": "success",
            "mean_speed": 1.0,
            "path_length_m": 150.0,
            "decisions_per_s": 10.0,
        }
        for i in range(20)
    ]
    (entry,) = summarize(rows, ["m"], ["dense"])
    assert entry["success_pct"] == 60.0
    assert (entry["success_ci95_low"], entry["success_ci95_high"]) == pytest.approx(wilson_interval(12, 20))
