"""Plants: the physical simulator, the GP surrogate (the paper's protocol) and real rigs.

Each is built from its config's ``_target_`` (``conf/plant/*.yaml``, :mod:`pmoloc.config.build`),
which
imports its module only then; any importable class or builder with the
:class:`pmoloc.types.Plant` interface works the same way.
"""

from __future__ import annotations

import math

from pmoloc.errors import PlantFault


def parse_command(u: object, plant: str) -> float:
    """A command in kPa as a finite float, or :class:`PlantFault` naming the plant."""
    try:
        value = float(u)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise PlantFault(f"{plant}: expected a numeric command in kPa, got {u!r}") from exc
    if not math.isfinite(value):
        raise PlantFault(f"{plant}: expected a finite command in kPa, got {u!r}")
    return value
