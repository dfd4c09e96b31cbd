"""PILCO's builder (``conf/controller/pilco.yaml``, ``pilco_fast.yaml``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from pmoloc.config.actuator import Actuator
from pmoloc.config.checks import from_section
from pmoloc.errors import ConfigError

if TYPE_CHECKING:
    from pmoloc.controllers.pilco.controller import PilcoController


def build_pilco(section: Mapping[str, Any], actuator: Actuator) -> PilcoController:
    """PILCO (``conf/controller/pilco.yaml``): its options, a ``model`` section, the bounds.

    Args:
        section: the section (``name``, the ``PilcoConfig`` keys and a ``model``
            sub-dict of :class:`~pmoloc.models.gp.GPConfig` keys); not modified.
        actuator: an object with ``u_min``, ``u_max``, ``x_min``, ``x_max``.

    Raises:
        ConfigError: naming ``controller.<key>`` for an unknown key or a bad value.
    """
    from pmoloc.controllers.pilco.controller import PilcoConfig, PilcoController
    from pmoloc.models.gp import GPConfig

    c = dict(section)
    model = from_section(GPConfig, c.pop("model", None) or {}, "controller.model")
    if model.history:
        raise ConfigError(
            "controller.model.history", "PILCO's moment matching needs a model without history (0)"
        )
    name = c.pop("name", "pilco")
    if not isinstance(name, str):
        raise ConfigError("controller.name", f"expected a string, got {name!r}")
    cfg = from_section(
        PilcoConfig,
        c,
        "controller",
        u_min=float(actuator.u_min),
        u_max=float(actuator.u_max),
        x_min=float(actuator.x_min),
        x_max=float(actuator.x_max),
    )
    return PilcoController(cfg, model, name=name)


build_pilco.lazy_imports = ("pmoloc.controllers.pilco.controller",)  # type: ignore[attr-defined]
