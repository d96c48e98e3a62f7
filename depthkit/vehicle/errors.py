"""Errors of the vehicle model."""

from __future__ import annotations

from depthkit.errors import InputError

__all__ = ["VehicleError"]


class VehicleError(InputError):
    """Impossible vehicle or timing parameters (radius, lags, limits, rates, horizon, top speed)."""
