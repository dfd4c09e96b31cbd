"""The physical simulator's builder (``conf/plant/sim.yaml``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pmoloc.config.actuator import Actuator
from pmoloc.config.checks import TARGET, check_kwargs, coerce
from pmoloc.errors import ConfigError
from pmoloc.types import Plant


def build_sim(section: Mapping[str, Any], actuator: Actuator) -> Plant:
    """The physical simulator (``conf/plant/sim.yaml``) of the actuator's ``physics``.

    Args:
        section: ``unit`` (null or a fabrication unit), and the
            :class:`~pmoloc.plants.sim.SoftActuatorSim` keyword arguments (``dt``, ``seed``,
            ``block_angle``, ``block_stiffness``).
        actuator: its ``physics`` section is required.

    Raises:
        ConfigError: naming ``plant.<key>`` (or ``actuator.physics`` if there is none).
    """
    from pmoloc.plants.sim import SoftActuatorSim

    if actuator.physics is None:
        raise ConfigError("actuator.physics", "plant=sim needs the actuator's physics section")
    p = dict(section)
    p.pop(TARGET, None)
    p.pop("name", None)
    unit = p.pop("unit", None)
    if unit is not None:
        unit = coerce(unit, int, "plant.unit")
        if unit < 0:
            raise ConfigError("plant.unit", f"expected null or an integer >= 0, got {unit}")
    kwargs = check_kwargs(SoftActuatorSim, p, "plant", exclude=("physics", "name"))
    if kwargs.get("seed", 0) < 0:
        raise ConfigError("plant.seed", f"expected an integer >= 0, got {kwargs['seed']}")
    block = kwargs.get("block_angle")
    if block is not None and not actuator.x_min <= block <= actuator.x_max:
        raise ConfigError(
            "plant.block_angle",
            f"expected null or an angle in the actuator's range [x_min, x_max] = "
            f"[{actuator.x_min:g}, {actuator.x_max:g}] deg, got {block:g}",
        )
    physics = actuator.physics if unit is None else actuator.physics.unit(unit)
    name = f"sim:{actuator.name}" + ("" if unit is None else f"/unit{unit}")
    return SoftActuatorSim(physics, name=name, **kwargs)


build_sim.lazy_imports = ("pmoloc.plants.sim",)  # type: ignore[attr-defined]
