"""The ``actuator`` config section: the bounds every controller uses, and the simulator's physics
(``conf/actuator/*.yaml``, docs/plants.md)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from pmoloc.config.checks import finite_number, from_section
from pmoloc.errors import ConfigError
from pmoloc.plants.sim import ActuatorPhysics


@dataclass(frozen=True)
class Actuator:
    """The actuator section: bounds used by every controller, and the simulator's physics."""

    name: str
    u_min: float
    u_max: float
    x_min: float
    x_max: float
    physics: ActuatorPhysics | None = None
    description: str = ""

    @staticmethod
    def from_config(section: Mapping[str, Any]) -> Actuator:
        s = dict(section)
        s.pop("tuning", None)  # defaults for the controller section, interpolated there
        for key in ("u_min", "u_max", "x_min", "x_max"):
            s[key] = finite_number(s.get(key), f"actuator.{key}")
        if not s["u_min"] < s["u_max"]:
            raise ConfigError(
                "actuator.u_min", f"u_min ({s['u_min']}) must be < u_max ({s['u_max']})"
            )
        if not s["x_min"] < s["x_max"]:
            raise ConfigError(
                "actuator.x_min", f"x_min ({s['x_min']}) must be < x_max ({s['x_max']})"
            )
        physics = s.pop("physics", None)
        act = from_section(Actuator, s, "actuator")
        if physics is not None:
            act = dataclasses.replace(
                act, physics=from_section(ActuatorPhysics, physics, "actuator.physics")
            )
            if act.u_max > act.physics.p_max:
                raise ConfigError(
                    "actuator.u_max",
                    f"u_max ({act.u_max}) exceeds the valve's range p_max ({act.physics.p_max})",
                )
        return act
