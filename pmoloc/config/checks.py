"""The factory's checks of a config section's keys and values.

Every builder validates its section with these: unknown keys, missing values and values not of
the annotated scalar type raise :class:`~pmoloc.errors.ConfigError` naming the key
(``controller.sigma_c``), before anything is built (docs/conventions.md).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from pmoloc.errors import ConfigError

TARGET = "_target_"  #: the config key naming what builds a section
BOUND_KEYS = frozenset({"u_min", "u_max", "x_min", "x_max"})  #: the actuator's, given to builders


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
                f"{prefix}.{given[0]}",
                f"not a {prefix} key: the bounds are the actuator's (set "
                f"actuator.{given[0]} to change them; expected one of {own})",
            )
        expected = f"unknown key (expected one of {own})"
        raise ConfigError(f"{prefix}.{unknown[0]}", expected)
    kwargs = {**section, **extra}
    hints = typing.get_type_hints(cls)
    for name, f in fields.items():
        if name not in kwargs:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{prefix}.{name}", "missing value")
            continue
        kwargs[name] = coerce(kwargs[name], hints.get(name), f"{prefix}.{name}")
    try:
        return cls(**kwargs)
    except ConfigError as exc:  # a library default key ("model.trainer") -> the config path
        leaf = exc.key.rsplit(".", 1)[-1]
        if exc.key.startswith(prefix) or leaf not in fields:
            raise
        raise ConfigError(f"{prefix}.{leaf}", exc.message) from None


def coerce(value: Any, hint: Any, key: str) -> Any:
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


def section_of(cfg: Mapping[str, Any], key: str) -> dict[str, Any]:
    """The section ``key`` of a config, as a ``dict``; :class:`ConfigError` if it is missing."""
    value = cfg.get(key)
    if not isinstance(value, Mapping):
        raise ConfigError(key, f"missing config section (got {value!r})")
    return dict(value)


def finite_number(value: Any, key: str) -> float:
    """``value`` as a finite float; :class:`ConfigError` naming ``key`` if it is not one."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ConfigError(key, f"expected a number, got {value!r}") from None
    if not np.isfinite(out):
        raise ConfigError(key, f"expected a finite number, got {value!r}")
    return out


def parameters(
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


def check_kwargs(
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
    params, hints, var_kw = parameters(fn)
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
        out[key] = value if value is None else coerce(value, hint, f"{prefix}.{key}")
    return out
