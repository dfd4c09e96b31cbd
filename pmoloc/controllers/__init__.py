"""Controllers: PMOLOC (the paper's method) and the baselines PILCO and ILMPC.

Each is built from its config's ``_target_`` (``conf/controller/*.yaml``,
:mod:`pmoloc.config.build`),
which imports its module only then: importing this package imports no controller (PILCO's
torch-heavy modules load for PILCO runs only). A controller of your own needs no entry here:
any importable class with the :class:`pmoloc.types.Controller` methods (README, "Adding a
controller").
"""

from __future__ import annotations

from pmoloc.errors import ConfigError


def check_bounds(u_min: float, u_max: float, x_min: float, x_max: float) -> None:
    """Every controller's bounds: ``u_min < u_max`` and ``x_min < x_max`` (actuator keys)."""
    if not u_min < u_max:
        raise ConfigError("actuator.u_min", f"u_min ({u_min}) must be < u_max ({u_max})")
    if not x_min < x_max:
        raise ConfigError("actuator.x_min", f"x_min ({x_min}) must be < x_max ({x_max})")
