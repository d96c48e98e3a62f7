"""Closed-loop navigation evaluation through simulated worlds (the paper's Table II)."""

from depthkit.navigation.run import NavConfig, RunResult, fly_course
from depthkit.navigation.scorers import geometry_scorer, ignore_obstacles_scorer

__all__ = ["NavConfig", "RunResult", "fly_course", "geometry_scorer", "ignore_obstacles_scorer"]
