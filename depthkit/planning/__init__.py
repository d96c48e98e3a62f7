"""Uncertainty-aware scoring of motion primitives and action selection."""

from depthkit.planning.planner import Decision, Planner, PlannerConfig
from depthkit.planning.unscented import SigmaPoints, sigma_points

__all__ = ["Decision", "Planner", "PlannerConfig", "SigmaPoints", "sigma_points"]
