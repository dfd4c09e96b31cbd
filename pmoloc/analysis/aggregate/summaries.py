"""A metric's confidence interval inside the range its name implies: a rate's
Clopper-Pearson CI, a positive quantity's log-normal CI, a fraction's bootstrap CI, else a t CI
(:func:`describe_metric`; :func:`ci_method` names it for the tables)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported where used: scipy loads when aggregating, not on import
    from pmoloc.analysis import stats

#: 0/1 per run: a Clopper-Pearson CI of the rate
RATE_METRICS = ("converged",)
#: positive per run (a t CI could reach below 0): a log-normal CI
POSITIVE_SUFFIXES = ("tracking_error", "_time_s", "_time_ms", "overshoot_pct", "_rmse_deg_mean")
#: in [0, 1] per run, not 0/1 (a run's mean coverage): a bootstrap CI
FRACTION_METRICS = ("model_coverage95_mean",)


def _kind(name: str) -> str:
    if name in RATE_METRICS:
        return "rate"
    if name in FRACTION_METRICS:
        return "fraction"
    return "positive" if name.endswith(POSITIVE_SUFFIXES) else "real"


def describe_metric(name: str, values: list[float]) -> stats.Summary:
    """The :class:`~pmoloc.analysis.stats.Summary` of metric ``name`` with a CI inside its range: a
    rate's Clopper-Pearson CI, a positive quantity's log-normal (Cox) CI, a fraction's
    bootstrap CI, else a t CI. Values outside the range the name implies get the t CI."""
    from pmoloc.analysis import stats

    finite = [v for v in values if math.isfinite(v)]
    kind = _kind(name)
    if kind == "rate" and all(v in (0.0, 1.0) for v in finite):
        return stats.describe_rate(values)
    if kind == "fraction" and all(0 <= v <= 1 for v in finite):
        return stats.describe_fraction(values)
    if kind == "positive" and all(v >= 0 for v in finite):
        return stats.describe_positive(values)
    return stats.describe(values)


def ci_method(name: str, values: list[float] | None = None) -> str:
    """How :func:`describe_metric` makes the CI of metric ``name`` (for the tables); with
    ``values``, of those: a positive quantity with a 0 among them has the bootstrap CI."""
    kind = _kind(name)
    if kind == "positive" and values is not None and any(v <= 0 for v in values):
        return "bootstrap"
    return {
        "rate": "Clopper-Pearson",
        "fraction": "bootstrap",
        "positive": "log-normal",
        "real": "t",
    }[kind]
