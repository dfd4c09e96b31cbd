"""The factory: a resolved config (a plain ``dict``) in, a validated :class:`Experiment` out.

``run.py`` composes the config with Hydra, resolves it and calls :func:`build_experiment`; the
library does not import Hydra. The sections' ``_target_`` are built by
:mod:`pmoloc.config.targets`, the library's builders live in :mod:`pmoloc.config.builders` and
the key checks in :mod:`pmoloc.config.checks` (docs/architecture.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pmoloc._moved import forward
from pmoloc.config.actuator import Actuator
from pmoloc.config.checks import (
    BOUND_KEYS,
    MAX_MAGNITUDE,
    TARGET,
    check_finite,
    check_kwargs,
    coerce,
    finite_number,
    from_section,
    section_of,
)
from pmoloc.config.targets import (
    PROTOCOL_MEMBERS,
    build_controller,
    build_plant,
    build_reference,
    import_target,
    instantiate,
    preload_target,
)
from pmoloc.errors import ConfigError
from pmoloc.loop import LoopConfig
from pmoloc.references import Reference
from pmoloc.types import Controller, Plant

__all__ = [
    "BOUND_KEYS",
    "MAX_MAGNITUDE",
    "MIN_DT",
    "PROTOCOL_MEMBERS",
    "TARGET",
    "Actuator",
    "Experiment",
    "MlflowSettings",
    "build_controller",
    "build_experiment",
    "build_plant",
    "build_reference",
    "check_finite",
    "check_kwargs",
    "coerce",
    "finite_number",
    "from_section",
    "import_target",
    "instantiate",
    "preload_target",
    "section_of",
]

#: The shortest control period ``plant.dt``, s: the simulator's internal integration step
#: (:class:`~pmoloc.plants.sim.SoftActuatorSim`'s ``substep``, docs/plants.md), of which every
#: period is a multiple. Checked before the reference is sampled at ``dt`` (a period of 1e-9 s
#: would ask for 4e10 samples, allocated in one call no signal can interrupt). A rig's is longer
#: (:data:`pmoloc.plants.hardware.MIN_DT_S`), checked by its builder.
MIN_DT = 0.005

#: names that moved to their owner, served from here for one release
__getattr__ = forward(__name__, "pmoloc.controllers.pmoloc", names=("MAX_CANDIDATES",))


@dataclass(frozen=True)
class MlflowSettings:
    """The ``mlflow`` config section (docs/conventions.md)."""

    tracking_uri: str | None = None
    experiment: str = "runs"
    run_name: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.experiment, str) or not self.experiment.strip():
            raise ConfigError(
                "mlflow.experiment", f"expected a non-empty name, got {self.experiment!r}"
            )
        if self.tracking_uri is not None and not isinstance(self.tracking_uri, str):
            raise ConfigError("mlflow.tracking_uri", f"expected a URI, got {self.tracking_uri!r}")


@dataclass
class Experiment:
    """Everything a closed-loop run needs, built and validated."""

    actuator: Actuator
    plant: Plant
    controller: Controller
    reference: Reference
    segments: list[np.ndarray]
    loop: LoopConfig
    dt: float
    mlflow: MlflowSettings


def build_experiment(cfg: Mapping[str, Any]) -> Experiment:
    """Build and validate everything from a resolved config (a plain nested ``dict``).

    Args:
        cfg: the sections ``actuator``, ``plant``, ``reference``, ``loop``, ``controller``
            and ``mlflow`` (``conf/config.yaml`` composed and resolved).

    Returns:
        The built experiment: the controller has been given the plant's control period.

    Raises:
        ConfigError: naming the first bad key, before anything runs: a non-finite number
            anywhere (:func:`check_finite`), then the sections' own checks.
    """
    check_finite(cfg)
    act = Actuator.from_config(section_of(cfg, "actuator"))
    plant_cfg = section_of(cfg, "plant")
    dt = finite_number(plant_cfg.get("dt", 0.1), "plant.dt")
    if not dt >= MIN_DT:
        raise ConfigError(
            "plant.dt",
            f"expected a control period >= {MIN_DT:g} s (the simulator's integration "
            f"step, pmoloc.config.build.MIN_DT), got {dt:g}",
        )
    reference = build_reference(section_of(cfg, "reference"), act, dt)
    reference.validate(act.x_min, act.x_max)
    segments = reference.segments(dt)
    loop_cfg = {"init_low": act.u_min, "init_high": act.u_max, **section_of(cfg, "loop")}
    loop = from_section(LoopConfig, loop_cfg, "loop")
    controller = build_controller(section_of(cfg, "controller"), act, dt)
    plant = build_plant(plant_cfg, act)
    if not math.isclose(float(plant.dt), dt, rel_tol=1e-9):
        raise ConfigError(
            "plant.dt", f"the plant {plant.name} runs at {plant.dt:g} s, but plant.dt is {dt:g} s"
        )
    ml = from_section(MlflowSettings, cfg.get("mlflow") or {}, "mlflow")
    return Experiment(act, plant, controller, reference, segments, loop, dt, ml)
