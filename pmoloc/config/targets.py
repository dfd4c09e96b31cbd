"""Build what a config section's ``_target_`` names: the factory's ``hydra.utils.instantiate``,
with validation (the library does not import Hydra).

**Instantiation, not registration.** The ``controller``, ``plant`` and ``reference`` sections
name what builds them in ``_target_``: an import path, ``package.module:attr`` or
``package.module.attr`` (Hydra's spelling), imported when the experiment is built -- a user's
controller in their own module needs no edit under ``pmoloc/``, and PILCO's torch-heavy
modules load only for PILCO runs. The target is called in one of two ways (:func:`instantiate`):

* a **builder**, a callable whose first two parameters are named ``section`` and
  ``actuator`` (the library's own, :mod:`pmoloc.config.builders`,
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
import importlib
import inspect
import math
from collections.abc import Callable, Mapping
from typing import Any

from pmoloc.config.actuator import Actuator
from pmoloc.config.checks import TARGET, check_kwargs, finite_number, parameters
from pmoloc.errors import ConfigError
from pmoloc.references import Reference
from pmoloc.types import Controller, Plant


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
            key,
            "missing value: the import path of what builds the section, e.g. "
            "'pmoloc.config.builders.pmoloc.build_pmoloc' or 'my_controllers.Mine'",
        )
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
    params, _, var_kw = parameters(target)
    if "actuator" in s:
        raise ConfigError(f"{key}.actuator", "reserved: the builder passes the actuator section")
    if dt is not None and "dt" in s:  # e.g. dt: ${plant.dt}
        given = finite_number(s.pop("dt"), f"{key}.dt")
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
        kwargs = {**check_kwargs(target, s, key, exclude=exclude), **context}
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


def preload_target(path: Any, key: str) -> None:
    """Import what a ``_target_`` will need: its module, and the modules a builder imports
    only when called (its ``lazy_imports`` attribute, e.g. :func:`build_pmoloc`'s).

    Raises:
        ConfigError: as :func:`import_target`.
    """
    target = import_target(path, key)
    for module in getattr(target, "lazy_imports", ()):
        importlib.import_module(module)
