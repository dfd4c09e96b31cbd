"""The receding-horizon PMOLOC's builder (``conf/controller/pmoloc_mpc.yaml``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from pmoloc.config.actuator import Actuator
from pmoloc.config.checks import TARGET, from_section
from pmoloc.errors import ConfigError

if TYPE_CHECKING:
    from pmoloc.controllers.mpc import PmolocMpcController


def build_pmoloc_mpc(section: Mapping[str, Any], actuator: Actuator) -> PmolocMpcController:
    """``conf/controller/pmoloc_mpc.yaml``: PMOLOC's keys, the MPC's and a ``model`` section."""
    from pmoloc.controllers.mpc import MpcConfig, PmolocMpcController
    from pmoloc.models.gp import GPConfig

    c = dict(section)
    c.pop(TARGET, None)
    model = from_section(GPConfig, c.pop("model", {}) or {}, "controller.model")
    name = c.pop("name", "pmoloc_mpc")
    bounds = {k: getattr(actuator, k) for k in ("u_min", "u_max", "x_min", "x_max")}
    if getattr(model, "history", 0):
        raise ConfigError(
            "controller.model.history",
            "the receding-horizon controller predicts from [angle, pressure] only; "
            "use controller=pmoloc for a history model",
        )
    return PmolocMpcController(from_section(MpcConfig, c, "controller", **bounds), model, name)


build_pmoloc_mpc.lazy_imports = ("pmoloc.controllers.mpc",)  # type: ignore[attr-defined]
