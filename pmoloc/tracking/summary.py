"""What a run's numbers are written as: the content of ``summary.json`` (strict JSON, one row
per iteration) and the rounding of MLflow metric values. The conventions are in
docs/conventions.md; the files are written by :class:`pmoloc.tracking.tracker.RunTracker`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

from pmoloc.results import IterationResult, RunResult


def defined_step(rise: Any, settling: Any, overshoot: Any) -> tuple[Any, Any, Any]:
    """A step's rise, settling and overshoot; all three ``None`` (not logged) when the step is
    undefined -- a zero-size step (:func:`pmoloc.metrics.step_info` gives NaN for all three,
    while a defined step always has an overshoot) -- else as they are (NaN: never settled)."""
    values = (rise, settling, overshoot)
    if all(v is None or (isinstance(v, float) and math.isnan(v)) for v in values):
        return None, None, None
    return values


METRIC_DIGITS = 6  #: significant digits of MLflow metric values


def significant(v: float, digits: int = METRIC_DIGITS) -> float:
    """``v`` rounded to ``digits`` significant digits (non-finite values as they are)."""
    return float(f"{v:.{digits}g}") if math.isfinite(v) else v


def strict_json(data: Any) -> str:
    """``data`` as strict JSON (RFC 8259): NaN and ±inf, undefined values, become ``null``."""

    def clean(v: Any) -> Any:
        if isinstance(v, Mapping):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        if isinstance(v, float | int) and not isinstance(v, bool):
            return v if math.isfinite(v) else None
        return v

    return json.dumps(clean(data), indent=2, allow_nan=False, default=float)


def summary_dict(result: RunResult, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The content of ``summary.json``: status, per-run metrics and per-iteration rows."""
    return {
        "status": result.status,
        "reason": result.reason,
        **result.metrics.to_dict(),
        "iterations": [iteration_row(r) for r in result.iterations],
        **(extra or {}),
    }


def iteration_row(r: IterationResult) -> dict[str, float | None]:
    """One per-iteration row of ``summary.json`` (the model's scores ``null`` without one)."""
    return {
        "iteration": r.index,
        "reference": r.reference_peak,
        "tracking_error": r.tracking_error,
        "relative_error": r.relative_error,
        "steady_state_error": r.steady_state_error,
        "rise_time_s": r.step.rise_time_s,
        "settling_time_s": r.step.settling_time_s,
        "overshoot_pct": r.step.overshoot_pct,
        "model_time_s": r.model_time_s,
        "policy_time_s": r.policy_time_s,
        "num_data": r.num_data,
        **r.model_metrics,
    }
