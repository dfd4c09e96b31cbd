"""PMOLOC's builder (``conf/controller/pmoloc.yaml``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pmoloc.config.actuator import Actuator
from pmoloc.config.checks import TARGET, from_section
from pmoloc.types import Controller


def build_pmoloc(section: Mapping[str, Any], actuator: Actuator) -> Controller:
    """PMOLOC (``conf/controller/pmoloc.yaml``): its options, a ``model`` section, the bounds.

    Args:
        section: ``name``, the :class:`~pmoloc.controllers.pmoloc.PmolocConfig` keys and a
            ``model`` sub-section of :class:`~pmoloc.models.gp.GPConfig` keys.
        actuator: the bounds ``u_min``, ``u_max``, ``x_min``, ``x_max``.

    Raises:
        ConfigError: naming ``controller.<key>``.
    """
    from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController
    from pmoloc.models.gp import GPConfig

    c = dict(section)
    c.pop(TARGET, None)
    model = from_section(GPConfig, c.pop("model", {}) or {}, "controller.model")
    name = c.pop("name", "pmoloc")
    bounds = {k: getattr(actuator, k) for k in ("u_min", "u_max", "x_min", "x_max")}
    cfg = from_section(PmolocConfig, c, "controller", **bounds)
    return PmolocController(cfg, model, name=name)


build_pmoloc.lazy_imports = ("pmoloc.controllers.pmoloc",)  # type: ignore[attr-defined]
