"""The deciding tests of the claims: per metric its smallest effect size of interest
(:data:`SESOI`, with why that size) and the test that decides it (:data:`DECIDERS`), and the
builders of a :class:`~experiments.figures.types.Primary` from per-seed values (a difference,
a slope over a swept parameter, censored iterations) and of the trends reported beside."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence

import numpy as np

from experiments.figures.rows import values
from experiments.figures.types import Primary, Rows, Test
from pmoloc.analysis import stats, verdicts

#: per metric: (smallest effect size of interest, unit, why that size)
SESOI: dict[str, tuple[float, str, str]] = {
    "error": (
        0.5,
        "°",
        "twice the simulator's angle-sensor noise (σ = 0.25°, "
        "conf/actuator/A.yaml): a smaller difference is within one measurement's noise",
    ),
    "overshoot": (
        2.0,
        "points",
        "2 points of the step: the paper's overshoots (2.4 %, 4.5 %, "
        "5 %) are told apart at that resolution, and sensor noise moves a 50° "
        "step's overshoot by far less",
    ),
    "settling": (
        0.3,
        "s",
        "three control periods of 0.1 s: settling is measured on the sample "
        "grid, and the paper gives it to 0.5 s (1, 1.5, 2 s)",
    ),
    "rate": (0.1, "", "10 points of a rate: one seed in 10, the rate's resolution"),
    "relative": (0.01, "", "1 % of the command: Algorithm 1's ε (loop.tolerance)"),
    "iterations": (1.0, "iterations", "one iteration: the unit the paper counts learning in"),
    "decision_ms": (10.0, "ms", "10 % of the 0.1 s control period a decision must fit in"),
    "model_rmse": (
        0.05,
        "°",
        "a fifth of the angle-sensor noise (σ = 0.25°), the floor of a one-step prediction's error",
    ),
}
#: per metric: the test that decides it and why that one
DECIDERS: dict[str, str] = {
    "error": "t test of the mean, median beside (an RMS over many samples: near-normal over seeds)",
    "overshoot": "sign-flip permutation test, BCa bootstrap CI, median beside (skewed, bounded "
    "below by 0)",
    "settling": "sign-flip permutation test, BCa bootstrap CI, median beside (skewed, bounded "
    "by the step's window)",
    "rate": "exact binomial test, Clopper–Pearson CI (0/1 outcomes: the exact permutation "
    "distribution of a rate is the binomial)",
    "relative": "sign-flip permutation test, BCa bootstrap CI, median beside (a worst-of-two "
    "ratio: skewed)",
    "iterations": "log-rank test of censored iterations to ε, Kaplan–Meier medians (a run that "
    "never reaches ε is censored at its length)",
    "decision_ms": "t test of the mean (wall time per decision, averaged over a run)",
    "model_rmse": "t test of the mean, median beside (an RMS over a run's transitions)",
}
_ROBUST = frozenset({"overshoot", "settling", "relative"})  #: decided by sign-flip / BCa


def magnitude(x: np.ndarray) -> float:
    """The largest finite magnitude the differences were computed from (rounding level)."""
    x = np.asarray(x, dtype=float)
    return float(np.max(np.abs(x[np.isfinite(x)]))) if np.isfinite(x).any() else 0.0


def primary(
    metric: str,
    name: str,
    d: Sequence[float],
    expect: str,
    magnitude: float | None = None,
    per: float = 1.0,
    unit: str | None = None,
    rationale: str = "",
) -> Primary:
    """A deciding test of ``metric`` (a key of :data:`SESOI`) on per-seed values ``d``.

    Args:
        d: paired differences, values minus a bound, or per-seed slopes (0 = no effect).
        magnitude: what ``d`` was computed from, for the rounding-level check.
        per: the SESOI is ``SESOI[metric] / per`` (a slope per decade or unit of a parameter
            whose swept range is ``per``).
        unit, rationale: override the metric's (a slope's unit; why ``per``).
    """
    value, base_unit, why = SESOI[metric]
    build = verdicts.signflip_evidence if metric in _ROBUST else verdicts.t_evidence
    ev = build(name, d, expect, value / per, magnitude)
    return Primary(
        ev,
        base_unit if unit is None else unit,
        why + (f"; {rationale}" if rationale else ""),
        DECIDERS[metric],
    )


def iterations_primary(name: str, a: tuple, b: tuple, expect: str) -> Primary:
    """Iterations to an event, ``a`` against ``b``
    (:func:`~experiments.figures.rows.event_times` of each)."""
    value, unit, why = SESOI["iterations"]
    return Primary(
        verdicts.logrank_evidence(name, *a, *b, expect, value), unit, why, DECIDERS["iterations"]
    )


def slope_primary(
    metric: str, rows: Rows, key: str, expect: str, log_x: bool, what: str
) -> Primary:
    """The per-seed least-squares slope of ``key`` over every parameter value of ``rows``
    (labels ``name=value[, ...]``), per decade (``log_x``) or per unit of the parameter; its
    SESOI is the metric's over the swept range (the slope that moves the metric by its SESOI
    from the first value to the last)."""
    labels = list(rows)
    params = [float(label.split("=")[1].split(",")[0]) for label in labels]
    grid = np.stack([values(rows, label, key) for label in labels])
    slopes, magnitude = stats.seed_slopes(params, grid, log_x=log_x)
    name = labels[0].split("=")[0]
    span = math.log10(params[-1] / params[0]) if log_x else params[-1] - params[0]
    per = f"decade of {name}" if log_x else f"unit of {name}"
    unit = f"{SESOI[metric][1]}/{'decade' if log_x else per}".replace("points/", "points per ")
    sign = "> 0" if expect == "greater" else "< 0"
    return primary(
        metric,
        f"{what}: slope per {per} over {', '.join(labels)}, {sign}",
        slopes,
        expect,
        magnitude,
        per=span,
        unit=unit,
        rationale=f"over the swept range of {name}, {params[0]:g} to {params[-1]:g}"
        + (f" ({span:g} decades)" if log_x else ""),
    )


def beside_trend(
    rows: Rows, key: str, expect: str | None, log_x: bool, what: str, timing: bool = False
) -> list[Test]:
    """The trend of ``key`` over the figure's parameter values and each adjacent step as a
    paired comparison (where a trend holds, where it flattens), reported beside."""
    labels = list(rows)
    params = [float(label.split("=")[1].split(",")[0]) for label in labels]
    grid = np.stack([values(rows, label, key) for label in labels])
    name = labels[0].split("=")[0]
    tests = [
        Test(
            f"{what} {expect or 'trend'} with {name} over {', '.join(labels)}",
            stats.trend(params, grid, expect, log_x=log_x),
            timing=timing,
        )
    ]
    sign = {"increasing": "greater", "decreasing": "less"}.get(expect or "")
    for lo, hi in itertools.pairwise(range(len(labels))):
        tests.append(
            Test(
                f"{what}, {labels[hi]} − {labels[lo]}",
                stats.paired(grid[hi], grid[lo], sign),
                timing=timing,
            )
        )
    return tests


def below_sesoi_primary(metric: str, name: str, x: Sequence[float]) -> Primary:
    """A deciding test that a metric is below its own SESOI ("no overshoot": within the
    smallest overshoot of interest of none). Shown below the SESOI *is* the equivalence
    statement (the upper half of a TOST against 0; the lower half holds by itself for a
    metric bounded below by 0), so no second TOST band is put around the bound: a mean
    overshoot shown inside (0, 2) points counts for the claim, not as negligible."""
    x = np.asarray(x, dtype=float)
    value = SESOI[metric][0]
    p = primary(metric, name, x - value, "less", magnitude(x))
    ev = dataclasses.replace(
        p.evidence,
        p_equivalence=math.nan,
        test=p.evidence.test + "; the bound is the SESOI: no TOST band around it",
    )
    return dataclasses.replace(p, evidence=ev)
