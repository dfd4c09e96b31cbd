"""Old import paths of moved modules, kept for one release.

A module that moved leaves a stub at its old path whose ``__getattr__`` is :func:`forward`:
``from pmoloc.build import build_pmoloc`` (or ``_target_: pmoloc.build.build_pmoloc`` in a
user's config) still works, with a ``DeprecationWarning`` that names the new path.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import warnings
from collections.abc import Callable, Mapping
from typing import Any


def _is_submodule(package: str, name: str) -> bool:
    if not hasattr(sys.modules.get(package), "__path__"):
        return False  # a flat module: it has no submodules
    return importlib.util.find_spec(f"{package}.{name}") is not None


def forward(
    old: str,
    new: str | None = None,
    names: tuple[str, ...] | None = None,
    moved: Mapping[str, str] | None = None,
) -> Callable[[str], Any]:
    """A module ``__getattr__`` that serves ``old``'s names from module ``new``, warning once
    per name looked up; only ``names`` if given (a module that still holds the rest). Names
    that went to other modules are in ``moved`` (name -> module); with ``new=None`` only those
    forward."""
    moved = dict(moved or {})
    if names is not None:
        names = (*names, *moved)
    elif new is None:
        names = tuple(moved)

    def __getattr__(name: str) -> Any:  # noqa: N807  (the module hook Python looks up)
        if (
            (name.startswith("__") and name.endswith("__"))
            or (names is not None and name not in names)
            or _is_submodule(old, name)
        ):  # a submodule of a package that replaced a module is its own: the import loads it
            raise AttributeError(f"module {old!r} has no attribute {name!r}")
        target = moved.get(name, new)
        gone = old if names is None else f"{old}.{name}"
        warnings.warn(
            f"{old}.{name} moved to {target}.{name}; {gone} goes away in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(importlib.import_module(target), name)

    return __getattr__
