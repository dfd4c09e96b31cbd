"""``smoke=true``: shrink a run for tests and quick looks, keeping every code path.

``smoke`` is a boolean (``true``/``false``; anything else is a :class:`ConfigError`:
``smoke=no`` is not false). Shrinking touches only values of the right type: a count that is
not an integer (``reference.num_steps=abc``, ``2.5``) is left as it is, for
:func:`pmoloc.config.build.build_experiment` to refuse naming its key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from pmoloc.errors import ConfigError

SMOKE_NUM_STEPS = 3
SMOKE_INIT_SAMPLES = 40
#: PILCO's policy search in a smoke run: line searches and evaluations per search (its fast
#: settings' budget), so that a smoke PILCO run takes seconds, not a minute
SMOKE_LINE_SEARCHES = 10


def check_smoke(cfg: Mapping[str, Any]) -> bool:
    """Whether a resolved config asks for a smoke run (no ``smoke`` key: no).

    Raises:
        ConfigError: naming ``smoke`` if it is not a boolean.
    """
    value = cfg.get("smoke", False)
    if not isinstance(value, bool):
        raise ConfigError("smoke", f"expected true or false, got {value!r}")
    return value


def _integer(value: Any) -> int | None:
    """``value`` as an ``int`` if it is an integer (``3``, ``3.0``), else ``None``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    if isinstance(value, float) and not value.is_integer():
        return None
    return int(value)


def _cap_integer(section: Any, key: str, cap: int) -> None:
    if isinstance(section, dict) and (n := _integer(section.get(key))) is not None:
        section[key] = min(n, cap)


def _cap_number(section: Any, key: str, cap: float) -> None:
    value = section.get(key) if isinstance(section, dict) else None
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        section[key] = min(float(value), cap)


def apply_smoke(cfg: dict[str, Any]) -> dict[str, Any]:
    """Shrink a resolved config in place (and return it): at most 3 reference segments
    (steps of 2 s; one step, sine and ramp for ``varying``), 40 initial samples, short
    hyperparameter fits, and PILCO's policy search capped at 10 line searches of 10
    evaluations in all. Values of the wrong type are left for the build to refuse.

    Raises:
        ConfigError: naming ``smoke`` if it is there and not a boolean.
    """
    check_smoke(cfg)
    ref = cfg.get("reference")
    if isinstance(ref, dict):
        _cap_integer(ref, "num_steps", SMOKE_NUM_STEPS)
        _cap_number(ref, "step_duration_s", 2.0)
        if isinstance(ref.get("values"), list | tuple):
            ref["values"] = list(ref["values"])[:SMOKE_NUM_STEPS]
        if "num_sines" in ref or "num_ramps" in ref:  # varying: one segment of each kind
            for key in ("num_steps", "num_sines", "num_ramps"):
                _cap_integer(ref, key, 1)
    _cap_integer(cfg.get("loop"), "num_init_samples", SMOKE_INIT_SAMPLES)
    controller = cfg.get("controller")
    if isinstance(controller, dict):
        _cap_integer(controller.get("model"), "first_iters", 20)
        _cap_integer(controller.get("model"), "refit_iters", 20)
        _cap_integer(controller, "line_searches", SMOKE_LINE_SEARCHES)
        if "max_evals" in controller:  # null is "no cap": a smoke run caps it
            if controller["max_evals"] is None:
                controller["max_evals"] = SMOKE_LINE_SEARCHES
            _cap_integer(controller, "max_evals", SMOKE_LINE_SEARCHES)
    return cfg
