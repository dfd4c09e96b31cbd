"""Build plants, controllers and references from a plain (resolved) config dictionary.

This is the one factory between the Hydra front end and the library: ``run.py`` composes the
config, resolves it to a ``dict`` and calls :func:`build_experiment`. The library does not
import Hydra: this module does the same job as ``hydra.utils.instantiate``, with validation.

**Instantiation, not registration.** The ``controller``, ``plant`` and ``reference`` sections
name what builds them in ``_target_``: an import path, ``package.module:attr`` or
``package.module.attr`` (Hydra's spelling), imported when the experiment is built -- a user's
controller in their own module needs no edit under ``pmoloc/``, and PILCO's torch-heavy
modules load only for PILCO runs. The target is called in one of two ways (:func:`instantiate`):

* a **builder**, a callable whose first two parameters are named ``section`` and
  ``actuator`` (the library's own: :func:`build_pmoloc`, :func:`build_sim`,
  :func:`pmoloc.controllers.ilmpc.build_ilmpc`, ...): ``target(section, actuator)`` with the
  whole section (``name`` included, ``_target_`` removed); it validates the section itself;
* anything else (a class, a factory function) is called with the section's keys as keyword
  arguments, ``target(**options)``, checked against its signature first: an unknown key, a
  missing value or a value not of the annotated type (``float``, ``int``, ``bool``, ``str``)
  raises :class:`~pmoloc.errors.ConfigError` naming ``controller.<key>``; value checks are
  the target's own (raise ``ConfigError("controller.<key>", ...)``).

Either way the target also gets, as keyword arguments when its signature names them (or takes
``**kwargs``): ``name`` (the section's; ``name`` is kept in every config: it is logged and used
in run names), ``actuator`` (the validated :class:`Actuator`: bounds and physics) and ``dt``
(the plant's control period ``plant.dt``, s). A section may repeat ``dt`` only with the plant's
value. The built object must satisfy its protocol (:class:`~pmoloc.types.Controller`,
:class:`~pmoloc.types.Plant`, :class:`~pmoloc.references.Reference`), else a ``ConfigError``
names ``<section>._target_``. Every other error names its key too (``controller.sigma_c``),
before anything runs.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib
import inspect
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pmoloc.errors import ConfigError
from pmoloc.loop import LoopConfig
from pmoloc.plants.sim import ActuatorPhysics
from pmoloc.references import Reference
from pmoloc.types import Controller, Plant

TARGET = "_target_"  #: the config key naming what builds a section
#: The most candidate actions M of a PMOLOC decision (``controller.num_candidates``). Measured
#: (actuator A, ``learn`` on 150 transitions, then one ``act``): the GP's decision cache takes
#: about 650 bytes per candidate -- a grid's basis at every fit, random candidates' at every
#: decision -- so 100 000 candidates take ~65 MB (1e7 took 7 GB, then failed to allocate), and
#: a decision ~0.03 s (grid) to ~0.09 s (random) on one core: about the 0.1 s control period,
#: beyond which no decision is made in time. The paper's largest M is 1200 (Fig. 9b).
MAX_CANDIDATES = 100_000
PROTOCOLS: dict[str, type] = {"controller": Controller, "plant": Plant, "reference": Reference}
BOUND_KEYS = frozenset({"u_min", "u_max", "x_min", "x_max"})  #: the actuator's, given to builders
#: The shortest control period ``plant.dt``, s: the simulator's internal integration step
#: (:class:`~pmoloc.plants.sim.SoftActuatorSim`'s ``substep``, docs/plants.md), of which every
#: period is a multiple. Checked before the reference is sampled at ``dt`` (a period of 1e-9 s
#: would ask for 4e10 samples, allocated in one call no signal can interrupt). A rig's is longer
#: (:data:`pmoloc.plants.hardware.MIN_DT_S`), checked by its builder.
MIN_DT = 0.005


def from_section(cls: type, section: Mapping[str, Any], prefix: str, **extra: Any) -> Any:
    """Instantiate dataclass ``cls`` from a config section.

    Unknown keys, missing values and values that are not of the field's type (``float``,
    ``int``, ``bool``, ``str``) raise :class:`ConfigError` naming ``prefix.key``; value checks
    are the dataclass's own ``__post_init__``. A ``_target_`` key is ignored. The fields given
    in ``extra`` are not the section's: a section that sets one is refused (a controller's
    ``u_max`` is the actuator's; it would otherwise be accepted, logged and ignored).

    Args:
        cls: the dataclass.
        section: the config section (keys of ``cls``'s fields).
        prefix: the section's config path, for error messages (``controller``).
        **extra: more field values, not checked against the section (the actuator's bounds).

    Returns:
        The instance of ``cls``.

    Raises:
        ConfigError: naming ``prefix.key``.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}
    section = {k: v for k, v in section.items() if k != TARGET}
    own = sorted(set(fields) - set(extra))
    unknown = sorted(set(section) - set(own))
    if unknown:
        given = sorted(set(unknown) & set(extra))
        if given and set(given) <= BOUND_KEYS:
            raise ConfigError(
                f"{prefix}.{given[0]}", f"not a {prefix} key: the bounds are the actuator's (set "
                f"actuator.{given[0]} to change them; expected one of {own})",
            )  # fmt: skip
        expected = f"unknown key (expected one of {own})"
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


#: the largest magnitude of a number in a config: 2^53 ~ 9e15 is float64's last exact
#: integer, and the squares the model and the costs form (1e30) stay far from overflow
#: (1.8e308); ``actuator.u_max=1e300`` overflowed to inf through the run
MAX_MAGNITUDE = 1e15


def check_finite(value: Any, key: str = "") -> None:
    """Refuse NaN and ±inf anywhere in a config: every number a run uses must be finite.

    Args:
        value: a resolved config, a section or a value (mappings and lists are walked).
        key: the config path of ``value`` (``""`` for the whole config).

    Raises:
        ConfigError: naming the first key with a non-finite number (``controller.sigma_c``;
            ``reference.values`` for an element of a list).
    """
    if isinstance(value, Mapping):
        for k, v in value.items():
            check_finite(v, f"{key}.{k}" if key else str(k))
    elif isinstance(value, list | tuple):
        for item in value:
            if isinstance(item, float) and not math.isfinite(item):
                raise ConfigError(key, f"expected finite numbers, got {list(value)!r}")
            check_finite(item, key)
    elif isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(key, f"expected a finite number, got {value!r}")
    elif (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and (abs(value) > MAX_MAGNITUDE)
    ):
        raise ConfigError(
            key,
            f"expected a magnitude of at most {MAX_MAGNITUDE:.0e} (larger "
            f"values overflow the squares of the model and the costs), got {value!r}",
        )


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


# ---------------------------------------------------------------- _target_
def import_target(path: Any, key: str) -> Callable[..., Any]:
    """The callable an import path names: ``package.module:attr`` or ``package.module.attr``.

    Args:
        path: the ``_target_`` value.
        key: its config key, for error messages (``controller._target_``).

    Returns:
        The imported class or function (its module is imported now, not before).

    Raises:
        ConfigError: naming ``key`` if the path is missing or malformed, its module cannot be
            found (or needs a module that cannot), it has no such attribute or it is not
            callable. Other errors of the module's own import propagate unchanged.
    """
    if path is None:
        raise ConfigError(
            key, "missing value: the import path of what builds the section, e.g. "
            "'pmoloc.config.build.build_pmoloc' or 'my_controllers.Mine'",
        )  # fmt: skip
    if (
        not isinstance(path, str)
        or path.count(":") > 1
        or not all(part.isidentifier() for part in path.strip().replace(":", ".").split("."))
        or ("." not in path and ":" not in path)
    ):
        raise ConfigError(key, f"expected an import path 'package.module.Class', got {path!r}")
    path = path.strip()
    if ":" in path:
        module_name, _, attr = path.partition(":")
        candidates = [(module_name, attr.split(".") if attr else [])]
    else:
        parts = path.split(".")  # the longest importable module prefix, then attributes
        candidates = [(".".join(parts[:i]), parts[i:]) for i in range(len(parts) - 1, 0, -1)]
    obj: Any = None
    for module_name, attrs in candidates:
        try:
            obj = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            missing = exc.name or ""
            if module_name == missing or module_name.startswith(missing + "."):
                continue  # this prefix is not a module: try a shorter one
            raise ConfigError(key, f"cannot import {path!r}: {exc}") from None
        for attr in attrs:
            if not hasattr(obj, attr):
                raise ConfigError(
                    key, f"cannot import {path!r}: {module_name!r} has no attribute {attr!r}"
                )
            obj = getattr(obj, attr)
        break
    else:
        raise ConfigError(key, f"cannot import {path!r}: no module named {candidates[-1][0]!r}")
    if not callable(obj):
        raise ConfigError(key, f"{path!r} is not a class or a function")
    return obj


def _parameters(
    fn: Callable[..., Any],
) -> tuple[dict[str, inspect.Parameter], dict[str, Any], bool]:
    """``fn``'s keyword-capable parameters, their type hints, and whether it takes ``**kwargs``."""
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):  # no introspectable signature: anything goes
        return {}, {}, True
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    params = {n: p for n, p in sig.parameters.items() if p.kind in kinds and n != "self"}
    var_kw = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values())
    hints: dict[str, Any] = {}
    sources = (fn, fn.__init__) if inspect.isclass(fn) else (fn,)
    for source in sources:
        try:
            hints.update(typing.get_type_hints(source))
        except Exception:  # unresolvable annotations: no type checks from them
            pass
    return params, hints, var_kw


def _check_kwargs(
    fn: Callable, section: Mapping[str, Any], prefix: str, exclude: tuple[str, ...] = ()
) -> dict[str, Any]:
    """Check a config section against ``fn``'s keyword parameters and their scalar types.

    Args:
        fn: the function or class the section's keys are passed to.
        section: the keys and values (a ``_target_`` key is ignored).
        prefix: the section's config path, for error messages.
        exclude: parameters the section may not set (given by the caller).

    Returns:
        The checked keyword arguments (integers as ``int``, numbers as ``float``).

    Raises:
        ConfigError: naming ``prefix.key``: an unknown key, a value of the wrong type.
    """
    params, hints, var_kw = _parameters(fn)
    out = {}
    for key, value in section.items():
        if key == TARGET:
            continue
        if key in exclude or (key not in params and not var_kw):
            allowed = sorted(k for k in params if k not in exclude)
            raise ConfigError(f"{prefix}.{key}", f"unknown key (expected one of {allowed})")
        hint = hints.get(key)
        if value is not None and typing.get_origin(hint) in (typing.Union, types.UnionType):
            hint = next((h for h in typing.get_args(hint) if h is not type(None)), None)
        out[key] = value if value is None else _coerce(value, hint, f"{prefix}.{key}")
    return out


PROTOCOL_MEMBERS: dict[str, tuple[type, tuple[str, ...]]] = {
    "controller": (Controller, ("name", "learn", "begin_iteration", "act")),
    "plant": (Plant, ("name", "dt", "reset", "step", "close")),
    "reference": (Reference, ("name", "segments", "validate")),
}


def instantiate(
    section: Mapping[str, Any],
    key: str,
    actuator: Actuator | None = None,
    dt: float | None = None,
) -> Any:
    """Build the object that a config section's ``_target_`` names (see the module docstring).

    Args:
        section: the resolved section, with ``_target_`` (and usually ``name``); not modified.
        key: the section's config path (``controller``, ``plant``, ``reference``): the prefix
            of error messages, and the protocol the result is checked against.
        actuator: passed as ``actuator`` (a builder's second argument).
        dt: the control period (s), passed as ``dt`` to a target that takes it; ``None``: not
            passed (the plant, whose own section holds ``dt``).

    Returns:
        The built object; if it has no ``name``, the section's is set on it.

    Raises:
        ConfigError: naming the key (``controller.gain``, ``controller._target_``).
    """
    s = copy.deepcopy(dict(section))
    path = s.pop(TARGET, None)
    target = import_target(path, f"{key}.{TARGET}")
    params, _, var_kw = _parameters(target)
    if "actuator" in s:
        raise ConfigError(f"{key}.actuator", "reserved: the builder passes the actuator section")
    if dt is not None and "dt" in s:  # e.g. dt: ${plant.dt}
        given = _number(s.pop("dt"), f"{key}.dt")
        if not math.isclose(given, dt, rel_tol=1e-9):
            raise ConfigError(
                f"{key}.dt",
                f"must be the plant's control period plant.dt = {dt:g} s, got {given:g}",
            )
    name = s.get("name")
    context = {
        k: v for k, v in (("name", name), ("actuator", actuator), ("dt", dt)) if v is not None
    }
    context = {k: v for k, v in context.items() if k in params or var_kw}  # what it takes
    if list(params)[:2] == ["section", "actuator"]:  # a builder: it checks its section itself
        obj = target(s, actuator, **({"dt": dt} if "dt" in context else {}))
    else:
        s.pop("name", None)
        exclude = ("name", "actuator") + (("dt",) if dt is not None else ())
        kwargs = {**_check_kwargs(target, s, key, exclude=exclude), **context}
        for param, p in params.items():
            if p.default is inspect.Parameter.empty and param not in kwargs:
                raise ConfigError(f"{key}.{param}", "missing value")
        obj = target(**kwargs)
    if name is not None and getattr(obj, "name", None) is None:
        try:
            obj.name = name
        except AttributeError:  # slots, frozen: the protocol check below says what is missing
            pass
    if key in PROTOCOL_MEMBERS:
        protocol, members = PROTOCOL_MEMBERS[key]
        if not isinstance(obj, protocol):
            missing = ", ".join(m for m in members if not hasattr(obj, m))
            raise ConfigError(
                f"{key}.{TARGET}",
                f"{path} built a {type(obj).__name__}, which is not a {protocol.__name__} "
                f"(missing: {missing}; see {protocol.__module__}.{protocol.__name__})",
            )
    return obj


def build_controller(section: Mapping[str, Any], actuator: Actuator, dt: float) -> Controller:
    """The controller of a ``controller`` section, given the actuator and the control period."""
    return instantiate(section, "controller", actuator, dt)


def build_plant(section: Mapping[str, Any], actuator: Actuator) -> Plant:
    """The plant of a ``plant`` section (its ``dt`` is one of the section's keys)."""
    return instantiate(section, "plant", actuator)


def build_reference(section: Mapping[str, Any], actuator: Actuator, dt: float) -> Reference:
    """The reference of a ``reference`` section (not yet checked against the actuator's range)."""
    return instantiate(section, "reference", actuator, dt)


# ---------------------------------------------------------------- the library's builders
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
    m = c.get("num_candidates")
    if isinstance(m, int | float) and not isinstance(m, bool) and m > MAX_CANDIDATES:
        raise ConfigError(
            "controller.num_candidates",
            f"expected at most {MAX_CANDIDATES} candidates (~650 bytes and ~1 us of a decision "
            f"each, see pmoloc.config.build.MAX_CANDIDATES), got {m:g}",
        )
    model = from_section(GPConfig, c.pop("model", {}) or {}, "controller.model")
    name = c.pop("name", "pmoloc")
    bounds = {k: getattr(actuator, k) for k in ("u_min", "u_max", "x_min", "x_max")}
    cfg = from_section(PmolocConfig, c, "controller", **bounds)
    return PmolocController(cfg, model, name=name)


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
        unit = _coerce(unit, int, "plant.unit")
        if unit < 0:
            raise ConfigError("plant.unit", f"expected null or an integer >= 0, got {unit}")
    kwargs = _check_kwargs(SoftActuatorSim, p, "plant", exclude=("physics", "name"))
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


build_pmoloc.lazy_imports = ("pmoloc.controllers.pmoloc",)  # type: ignore[attr-defined]
build_sim.lazy_imports = ("pmoloc.plants.sim",)  # type: ignore[attr-defined]


def preload_target(path: Any, key: str) -> None:
    """Import what a ``_target_`` will need: its module, and the modules a builder imports
    only when called (its ``lazy_imports`` attribute, e.g. :func:`build_pmoloc`'s).

    Raises:
        ConfigError: as :func:`import_target`.
    """
    target = import_target(path, key)
    for module in getattr(target, "lazy_imports", ()):
        importlib.import_module(module)


# ---------------------------------------------------------------- the experiment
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
    act = Actuator.from_config(_section(cfg, "actuator"))
    plant_cfg = _section(cfg, "plant")
    dt = _number(plant_cfg.get("dt", 0.1), "plant.dt")
    if not dt >= MIN_DT:
        raise ConfigError(
            "plant.dt", f"expected a control period >= {MIN_DT:g} s (the simulator's integration "
            f"step, pmoloc.config.build.MIN_DT), got {dt:g}",
        )  # fmt: skip
    reference = build_reference(_section(cfg, "reference"), act, dt)
    reference.validate(act.x_min, act.x_max)
    segments = reference.segments(dt)
    loop_cfg = {"init_low": act.u_min, "init_high": act.u_max, **_section(cfg, "loop")}
    loop = from_section(LoopConfig, loop_cfg, "loop")
    controller = build_controller(_section(cfg, "controller"), act, dt)
    plant = build_plant(plant_cfg, act)
    if not math.isclose(float(plant.dt), dt, rel_tol=1e-9):
        raise ConfigError(
            "plant.dt", f"the plant {plant.name} runs at {plant.dt:g} s, but plant.dt is {dt:g} s"
        )
    ml = from_section(MlflowSettings, cfg.get("mlflow") or {}, "mlflow")
    return Experiment(act, plant, controller, reference, segments, loop, dt, ml)
