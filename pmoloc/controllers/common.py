"""What every controller shares: the checks of its bounds and valve resolution, and the
quantisation of a command to the valve's resolution within the bounds."""

from __future__ import annotations

import math

import numpy as np

from pmoloc.errors import ConfigError


def check_bounds(u_min: float, u_max: float, x_min: float, x_max: float) -> None:
    """Every controller's bounds: ``u_min < u_max`` and ``x_min < x_max`` (actuator keys)."""
    if not u_min < u_max:
        raise ConfigError("actuator.u_min", f"u_min ({u_min}) must be < u_max ({u_max})")
    if not x_min < x_max:
        raise ConfigError("actuator.x_min", f"x_min ({x_min}) must be < x_max ({x_max})")


def check_resolution(resolution: float) -> None:
    """``controller.resolution``, the valve's resolution in kPa: finite and ``>= 0``."""
    if not (math.isfinite(resolution) and resolution >= 0):
        raise ConfigError("controller.resolution", f"must be >= 0, got {resolution}")


def quantise(u: float, resolution: float, low: float, high: float) -> float:
    """The command ``u`` (kPa) clipped to ``[low, high]`` and, for ``resolution > 0``, rounded
    to a multiple of it, then clipped again (a bound need not be a multiple)."""
    u = float(np.clip(u, low, high))
    if resolution > 0:
        u = float(np.clip(np.round(u / resolution) * resolution, low, high))
    return u
