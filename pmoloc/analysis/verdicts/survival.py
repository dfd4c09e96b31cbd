"""Iterations to an event as censored data: Kaplan-Meier medians (:func:`km_median`), the
log-rank test (:func:`logrank`), restricted mean times, and the
:class:`~pmoloc.analysis.verdicts.evidence.Evidence` they make (:func:`logrank_evidence`)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as st

from pmoloc.analysis.stats.sample import ToDict
from pmoloc.analysis.verdicts.evidence import ALPHA, Evidence, check_claim


def censored(events: Sequence[int | None], lengths: Sequence[int]) -> st.CensoredData:
    """Iterations to an event as censored data: ``events[i]`` the 0-based iteration of the
    event (``None``: not within the run), ``lengths[i]`` the run's iterations. An event at
    iteration ``k`` took ``k + 1`` iterations; a run without one took more than its length
    (right-censored there), never "length + 1"."""
    if len(events) != len(lengths):
        raise ValueError(f"events and lengths differ in length: {len(events)}, {len(lengths)}")
    done = [float(k) + 1 for k in events if k is not None]
    right = [float(m) for k, m in zip(events, lengths, strict=True) if k is None]
    return st.CensoredData(uncensored=done, right=right)


@dataclass(frozen=True)
class Median(ToDict):
    """Kaplan–Meier median time to the event, with a (1 − α) CI (inf: not reached)."""

    n: int
    events: int
    median: float
    ci_low: float
    ci_high: float


def _first_at_or_below(t: np.ndarray, s: np.ndarray, level: float) -> float:
    hit = np.nonzero(s <= level + 1e-12)[0]  # KM steps are products of ratios: rounding
    return float(t[hit[0]]) if hit.size else math.inf


def km_median(data: st.CensoredData, alpha: float = ALPHA) -> Median:
    """Kaplan–Meier median (the first time the survival estimate is <= 0.5) by
    ``scipy.stats.ecdf``, its CI from the pointwise log-log (1 − α) CI of the survival
    function (Brookmeyer–Crowley style: the times whose band contains 0.5)."""
    sf = st.ecdf(data).sf
    t, s = sf.quantiles, sf.probabilities
    with warnings.catch_warnings():  # undefined where the estimate is 0 or 1: NaN, handled
        warnings.simplefilter("ignore", RuntimeWarning)
        ci = sf.confidence_interval(1 - alpha, method="log-log")
    lo = np.nan_to_num(ci.low.probabilities, nan=0.0)
    hi = np.nan_to_num(ci.high.probabilities, nan=1.0)
    return Median(
        len(data),
        len(data) - int(data.num_censored()),
        _first_at_or_below(t, s, 0.5),
        _first_at_or_below(t, lo, 0.5),
        _first_at_or_below(t, hi, 0.5),
    )


@dataclass(frozen=True)
class LogRank(ToDict):
    """The log-rank test of two arms' times to the event."""

    statistic: float  #: z = (O_a - E_a) / sqrt(V); z < 0: ``a`` has fewer events than expected
    p_value: float  #: two-sided
    median_a: Median
    median_b: Median


def logrank(a: st.CensoredData, b: st.CensoredData, alpha: float = ALPHA) -> LogRank:
    """``scipy.stats.logrank`` of two arms, with their Kaplan–Meier medians."""
    res = st.logrank(a, b)
    return LogRank(
        float(res.statistic), float(res.pvalue), km_median(a, alpha), km_median(b, alpha)
    )


def restricted_mean(data: st.CensoredData, horizon: int) -> float:
    """Restricted mean time to the event up to ``horizon`` iterations: the area under the
    Kaplan–Meier survival curve (``scipy.stats.ecdf``) over [0, horizon]. Times are whole
    iterations, so the area is ``sum_{k=0}^{horizon-1} S(k)``; finite however many runs are
    censored, unlike the mean or (when fewer than half have the event) the median."""
    sf = st.ecdf(data).sf
    return float(np.sum(sf.evaluate(np.arange(horizon, dtype=float))))


def logrank_evidence(
    name: str,
    events_a: Sequence[int | None],
    lengths_a: Sequence[int],
    events_b: Sequence[int | None],
    lengths_b: Sequence[int],
    expect: str,
    sesoi: float,
    alpha: float = ALPHA,
) -> Evidence:
    """Iterations to an event in two arms as censored data (:func:`censored`): decided by the
    log-rank test (:func:`logrank`), never by "run length + 1" in a t test.

    The effect is the difference ``a - b`` of the restricted mean iterations to the event up
    to the shortest run (:func:`restricted_mean`; < 0: ``a`` gets there sooner); the p is the
    log-rank test's; the Kaplan–Meier medians with their CIs are in ``test``. There is no
    equivalence form of the log-rank test: ``p_equivalence`` is NaN, so this evidence never
    makes a claim *equivalent*. Its power is the t approximation on the restricted times
    (spread ``sqrt(var_a + var_b)`` of the times capped at the shortest run), at the SESOI in
    iterations. Fewer than 3 runs in an arm, or no event in either, decide nothing.
    """
    check_claim(expect, sesoi)
    a, b = censored(events_a, lengths_a), censored(events_b, lengths_b)
    na, nb = len(lengths_a), len(lengths_b)
    n_events = (na - int(a.num_censored())) + (nb - int(b.num_censored())) if na and nb else 0
    horizon = int(min([*lengths_a, *lengths_b], default=0))

    def capped(events: Sequence[int | None], lengths: Sequence[int]) -> np.ndarray:
        return np.array(
            [min(m if k is None else k + 1, horizon) for k, m in zip(events, lengths, strict=True)],
            dtype=float,
        )

    line = f"log-rank test of iterations to the event, n = {na} + {nb}, censored at run end"
    why = ""
    if min(na, nb) < 3:
        why = f"n = {min(na, nb)} < 3 in an arm"
    elif n_events == 0:
        why = "no run reached the event in either arm"
    ca, cb = (capped(events_a, lengths_a), capped(events_b, lengths_b)) if not why else ((), ())
    var = float(np.var(ca, ddof=1) + np.var(cb, ddof=1)) if not why else math.nan
    sd = math.sqrt(var) if var > 0 else math.nan
    if why:
        return Evidence.undecided(
            name, na + nb, expect, sesoi, sd, 0.0, "t", f"{line}; decides nothing: {why}"
        )
    lr = logrank(a, b, alpha)
    est = restricted_mean(a, horizon) - restricted_mean(b, horizon)
    ma, mb = lr.median_a, lr.median_b
    km = (
        f"; Kaplan–Meier medians {ma.median:g} [{ma.ci_low:g}, {ma.ci_high:g}] vs "
        f"{mb.median:g} [{mb.ci_low:g}, {mb.ci_high:g}] iterations ({ma.events}/{ma.n} and "
        f"{mb.events}/{mb.n} reached it); effect: restricted mean difference over the first "
        f"{horizon} iterations"
    )
    p = lr.p_value if math.isfinite(lr.p_value) else math.nan
    return Evidence(
        name,
        na + nb,
        float(est),
        float(ma.median - mb.median) if math.isfinite(ma.median - mb.median) else math.nan,
        math.nan,
        math.nan,
        p,
        math.nan,
        expect,
        float(sesoi),
        sd,
        0.0,
        "t",
        line + km,
    )
