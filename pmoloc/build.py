"""Build plants, controllers and references from a plain (resolved) config dictionary.

This is the one factory between the Hydra front end and the library: ``run.py`` composes the
config, resolves it to a ``dict`` and calls :func:`build_experiment`. Every section is checked
against the dataclass it becomes -- an unknown key or a bad value raises
:class:`pmoloc.errors.ConfigError` naming the key (``controller.sigma_c``) before anything runs.

Registries map a config ``name`` to its builder; adding a controller or plant is one entry
(see README, "Adding an actuator or a controller").
"""

from __future__ import annotations

import dataclasses
import inspect
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pmoloc.controllers.ilmpc import build_ilmpc
from pmoloc.controllers.pilco import build_pilco
from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController
from pmoloc.errors import ConfigError
from pmoloc.loop import LoopConfig
from pmoloc.models.gp import GPConfig
from pmoloc.plants.hardware import build_hardware
from pmoloc.plants.sim import ActuatorPhysics, SoftActuatorSim
from pmoloc.plants.surrogate import build_gp_surrogate
from pmoloc.references import RandomSteps, Reference, Steps, Varying
from pmoloc.types import Controller, Plant


def from_section(cls: type, section: Mapping[str, Any], prefix: str, **extra: Any) -> Any:
    """Instantiate dataclass ``cls`` from a config section.

    Unknown keys, missing values and values that are not of the field's type (``float``,
    ``int``, ``bool``, ``str``) raise :class:`ConfigError` naming ``prefix.key``; value checks
    are the dataclass's own ``__post_init__``.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(section) - set(fields))
    if unknown:
        expected = f"unknown key (expected one of {sorted(fields)})"
        raise ConfigError(f"{prefix}.{unknown[0]}", expected)
    kwargs = {**section, **extra}
    hints = typing.get_type_hints(cls)
    for name, f in fields.items():
        if name not in kwargs:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{prefix}.{name}", "missing value")
            continue
        kwargs[name] = _coerce(kwargs[name], hints.get(name), f"{prefix}.{name}")
    try:
        return cls(**kwargs)
    except ConfigError as exc:  # a library default key ("model.trainer") -> the config path
        leaf = exc.key.rsplit(".", 1)[-1]
        if exc.key.startswith(prefix) or leaf not in fields:
            raise
        raise ConfigError(f"{prefix}.{leaf}", exc.message) from None


def _coerce(value: Any, hint: Any, key: str) -> Any:
    """Check ``value`` against a scalar type hint (``float``, ``int``, ``bool``, ``str``)."""
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
            raise ConfigError(key, f"expected an integer, got {value!r}")
        return int(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(key, f"expected a number, got {value!r}")
        return float(value)
    if hint is str and not isinstance(value, str):
        raise ConfigError(key, f"expected a string, got {value!r}")
    return value


def _section(cfg: Mapping[str, Any], key: str) -> dict[str, Any]:
    value = cfg.get(key)
    if not isinstance(value, Mapping):
        raise ConfigError(key, f"missing config section (got {value!r})")
    return dict(value)


def _number(value: Any, key: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ConfigError(key, f"expected a number, got {value!r}") from None
    if not np.isfinite(out):
        raise ConfigError(key, f"expected a finite number, got {value!r}")
    return out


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
            s[key] = _number(s.get(key), f"actuator.{key}")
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


@dataclass(frozen=True)
class MlflowSettings:
    """The ``mlflow`` config section (DESIGN §10)."""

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


# ---------------------------------------------------------------- registries
def _build_pmoloc(c: dict[str, Any], act: Actuator) -> Controller:
    model = from_section(GPConfig, c.pop("model", {}) or {}, "controller.model")
    name = c.pop("name")
    cfg = from_section(
        PmolocConfig,
        c,
        "controller",
        u_min=act.u_min,
        u_max=act.u_max,
        x_min=act.x_min,
        x_max=act.x_max,
    )
    return PmolocController(cfg, model, name=name)


CONTROLLERS: dict[str, Callable[[dict[str, Any], Actuator], Controller]] = {
    "pmoloc": _build_pmoloc,
    "pmoloc_quadratic": _build_pmoloc,
    "ilmpc": build_ilmpc,
    "pilco": build_pilco,
}


def _build_sim(p: dict[str, Any], act: Actuator) -> Plant:
    if act.physics is None:
        raise ConfigError("actuator.physics", "plant=sim needs the actuator's physics section")
    p.pop("name")
    unit = p.pop("unit", None)
    if unit is not None:
        unit = _coerce(unit, int, "plant.unit")
        if unit < 0:
            raise ConfigError("plant.unit", f"expected null or an integer >= 0, got {unit}")
    kwargs = _check_kwargs(SoftActuatorSim.__init__, p, "plant", exclude=("physics", "name"))
    if kwargs.get("seed", 0) < 0:
        raise ConfigError("plant.seed", f"expected an integer >= 0, got {kwargs['seed']}")
    physics = act.physics if unit is None else act.physics.unit(unit)
    name = f"sim:{act.name}" + ("" if unit is None else f"/unit{unit}")
    return SoftActuatorSim(physics, name=name, **kwargs)


def _check_kwargs(
    fn: Callable, section: Mapping[str, Any], prefix: str, exclude: tuple[str, ...] = ()
) -> dict[str, Any]:
    """Check a config section against ``fn``'s keyword parameters and their scalar types."""
    params = inspect.signature(fn).parameters
    hints = typing.get_type_hints(fn)
    out = {}
    for key, value in section.items():
        if key not in params or key in exclude or key == "self":
            allowed = sorted(k for k in params if k not in (*exclude, "self"))
            raise ConfigError(f"{prefix}.{key}", f"unknown key (expected one of {allowed})")
        hint = hints.get(key)
        if value is not None and typing.get_origin(hint) in (typing.Union, types.UnionType):
            hint = next((h for h in typing.get_args(hint) if h is not type(None)), None)
        out[key] = value if value is None else _coerce(value, hint, f"{prefix}.{key}")
    return out


PLANTS: dict[str, Callable[[dict[str, Any], Actuator], Plant]] = {
    "sim": _build_sim,
    "hardware": build_hardware,
    "gp_surrogate": build_gp_surrogate,
}

REFERENCES: dict[str, type] = {"random_steps": RandomSteps, "steps": Steps, "varying": Varying}


def _build_reference(r: dict[str, Any]) -> Reference:
    name = r.pop("name", None)
    if name not in REFERENCES:
        raise ConfigError("reference.name", f"expected one of {sorted(REFERENCES)}, got {name!r}")
    cls = REFERENCES[name]
    return cls(**_check_kwargs(cls.__init__, r, "reference"))


def _lookup(registry: Mapping[str, Any], section: dict[str, Any], key: str) -> Any:
    name = section.get("name")
    if name not in registry:
        raise ConfigError(f"{key}.name", f"expected one of {sorted(registry)}, got {name!r}")
    return registry[name]


def build_experiment(cfg: Mapping[str, Any]) -> Experiment:
    """Build and validate everything from a resolved config (a plain nested ``dict``)."""
    act = Actuator.from_config(_section(cfg, "actuator"))
    plant_cfg = _section(cfg, "plant")
    dt = _number(plant_cfg.get("dt", 0.1), "plant.dt")
    reference = _build_reference(_section(cfg, "reference"))
    reference.validate(act.x_min, act.x_max)
    segments = reference.segments(dt)
    loop_cfg = {"init_low": act.u_min, "init_high": act.u_max, **_section(cfg, "loop")}
    loop = from_section(LoopConfig, loop_cfg, "loop")
    ctrl_cfg = _section(cfg, "controller")
    controller = _lookup(CONTROLLERS, ctrl_cfg, "controller")(ctrl_cfg, act)
    plant = _lookup(PLANTS, plant_cfg, "plant")(plant_cfg, act)
    ml = from_section(MlflowSettings, cfg.get("mlflow") or {}, "mlflow")
    return Experiment(act, plant, controller, reference, segments, loop, dt, ml)
