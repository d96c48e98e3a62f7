"""Evaluations of trained models against the paper's comparisons."""

from depthkit.eval.recon import ReconResult, ReconRow, evaluate_recon

__all__ = ["ReconResult", "ReconRow", "evaluate_recon"]
