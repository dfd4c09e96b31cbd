"""Old import paths of moved modules, kept for one release.

A module that moved leaves a stub at its old path whose ``__getattr__`` is :func:`forward`:
``from pmoloc.build import build_pmoloc`` (or ``_target_: pmoloc.build.build_pmoloc`` in a
user's config) still works, with a ``DeprecationWarning`` that names the new path.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable
from typing import Any


def forward(old: str, new: str, names: tuple[str, ...] | None = None) -> Callable[[str], Any]:
    """A module ``__getattr__`` that serves ``old``'s names from module ``new``, warning once
    per name looked up; only ``names`` if given (a module that still holds the rest)."""

    def __getattr__(name: str) -> Any:  # noqa: N807  (the module hook Python looks up)
        if (name.startswith("__") and name.endswith("__")) or (
            names is not None and name not in names
        ):
            raise AttributeError(f"module {old!r} has no attribute {name!r}")
        gone = old if names is None else f"{old}.{name}"
        warnings.warn(
            f"{old}.{name} moved to {new}.{name}; {gone} goes away in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(importlib.import_module(new), name)

    return __getattr__
