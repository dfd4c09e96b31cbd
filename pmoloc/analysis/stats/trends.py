"""A monotone trend of a metric over a parameter, paired by seed: the t CI of the mean
per-seed least-squares slope decides (:func:`trend`), guarded against non-monotone shapes."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as st

from pmoloc.analysis.stats.comparisons import wilcoxon_p
from pmoloc.analysis.stats.intervals import describe, verdict
from pmoloc.analysis.stats.sample import ToDict, check_choice, degenerate, pct, vector

_TRENDS = {"increasing": "greater", "decreasing": "less", None: None}  #: trend -> slope sign


@dataclass(frozen=True)
class Trend(ToDict):
    """A monotone trend of a metric over a parameter, paired over seeds."""

    params: tuple[float, ...]  #: the P parameter values, strictly increasing
    n: int  #: seeds with a finite value at every parameter
    mean_slope: float  #: mean per-seed LS slope (metric units per unit x, or per decade)
    ci_low: float  #: t CI of mean_slope (decides the verdict, see :func:`trend`)
    ci_high: float
    p_value: float  #: two-sided Wilcoxon signed-rank p of the per-seed slopes
    spearman: float  #: mean over seeds of Spearman's rho(x, metric), descriptive
    log_x: bool  #: slope taken against log10(param)
    expect: str | None  #: "increasing", "decreasing" or None
    verdict: str
    test: str  #: one line saying exactly what decided the verdict


def _slopes(
    params: Sequence[float], values: Sequence[Sequence[float | None]] | np.ndarray, log_x: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """``(params, x, kept values (P, n), per-seed LS slopes (n,), their rounding magnitude)``."""
    p = vector("params", params)
    if p.size < 2 or not np.all(np.isfinite(p)) or not np.all(np.diff(p) > 0):
        raise ValueError(f"params must be >= 2 finite, increasing values, got {p.tolist()}")
    if log_x and not np.all(p > 0):
        raise ValueError(f"log_x needs params > 0, got {p.tolist()}")
    y = np.asarray(values, dtype=float)
    if y.ndim != 2 or y.shape[0] != p.size:
        raise ValueError(f"values must have shape (P, S) = ({p.size}, S), got {y.shape}")
    y = y[:, np.all(np.isfinite(y), axis=0)]  # (P, n)
    x = np.log10(p) if log_x else p
    xc = x - x.mean()
    slopes = xc @ (y - y.mean(axis=0)) / (xc @ xc)  # (n,)
    # rounding of y (~eps * max|y|) moves a slope by up to ~eps * max|y| * sum|xc| / (xc @ xc)
    magnitude = (float(np.max(np.abs(y))) if y.size else 0.0) * float(
        np.sum(np.abs(xc)) / (xc @ xc)
    )
    return p, x, y, slopes, magnitude


def seed_slopes(
    params: Sequence[float],
    values: Sequence[Sequence[float | None]] | np.ndarray,
    log_x: bool = False,
) -> tuple[np.ndarray, float]:
    """The per-seed least-squares slopes :func:`trend` averages, and their rounding magnitude.

    Same arguments as :func:`trend`; returns ``(slopes (n,), magnitude)`` for
    :func:`pmoloc.analysis.verdicts.t_evidence` (``magnitude`` is the size of a slope's rounding
    error per eps, for :func:`degenerate`).
    """
    _, _, _, slopes, magnitude = _slopes(params, values, log_x)
    return slopes, magnitude


def trend(
    params: Sequence[float],
    values: Sequence[Sequence[float | None]] | np.ndarray,
    expect: str | None,
    log_x: bool = False,
    confidence: float = 0.95,
) -> Trend:
    """Test a monotone trend of a metric over a parameter, by the t CI of the mean slope.

    Each seed's least-squares slope of metric vs x is computed and the verdict is that of the t
    CI of their mean ("increasing" = slope > 0), with one guard against non-monotone shapes: a
    claimed trend is ``"reproduced"`` only if no adjacent step ``params[p] -> params[p + 1]``
    goes significantly the other way (paired t CI of the step entirely on the wrong side of 0);
    otherwise it is ``"inconclusive"`` and ``test`` names the step. With ``expect=None`` the
    verdict is the descriptive ``"increasing"`` / ``"decreasing"`` or ``"inconclusive"``.

    Args:
        params: shape ``(P,)``, ``P >= 2`` strictly increasing values (> 0 if ``log_x``).
        values: shape ``(P, S)``, row ``p`` the metric at ``params[p]`` for seeds ``0..S-1``.
            Seeds (columns) with any non-finite value are dropped.
        expect: ``"increasing"``, ``"decreasing"`` or ``None``.
        log_x: take the slope against ``log10(params)`` (for parameters spanning decades).
        confidence: coverage of the CIs.

    Raises:
        ValueError: for bad shapes, params or ``expect``.
    """
    check_choice("expect", expect, _TRENDS)
    p, _, y, slopes, magnitude = _slopes(params, values, log_x)
    why = degenerate(slopes, magnitude)
    ry = st.rankdata(y, axis=0) - (p.size + 1) / 2  # centred ranks of each seed's metric
    rx = np.arange(p.size) - (p.size - 1) / 2  # centred ranks of the (increasing) params
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = (rx @ ry) / np.sqrt((rx @ rx) * np.sum(ry**2, axis=0))  # NaN for a constant seed
    rho = rho[np.isfinite(rho)]
    s = describe(slopes, confidence)
    word = verdict(s.ci_low, s.ci_high, _TRENDS[expect])
    if expect is None:
        word = {"less": "decreasing", "greater": "increasing"}.get(word, word)
    xname = "log10(param)" if log_x else "param"
    test = f"t {pct(confidence)} CI of the mean per-seed LS slope vs {xname}, n = {s.n} seeds"
    if why and word != "inconclusive":
        word, test = "inconclusive", test + f"; inconclusive: {why}"
    if word == "reproduced":  # the monotonicity guard
        against = "less" if expect == "increasing" else "greater"
        for i in range(p.size - 1):
            step = describe(y[i + 1] - y[i], confidence)
            if verdict(step.ci_low, step.ci_high, None) == against:
                word = "inconclusive"
                test += f"; not monotone: step {p[i]:g} -> {p[i + 1]:g} significantly {against}"
                break
    return Trend(
        params=tuple(float(v) for v in p),
        n=s.n,
        mean_slope=s.mean,
        ci_low=s.ci_low,
        ci_high=s.ci_high,
        p_value=wilcoxon_p(slopes),
        spearman=float(np.mean(rho)) if rho.size else math.nan,
        log_x=bool(log_x),
        expect=expect,
        verdict=word,
        test=test + "; Wilcoxon signed-rank p of the slopes reported",
    )
