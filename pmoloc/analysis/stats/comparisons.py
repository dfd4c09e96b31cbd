"""Two methods compared paired by seed: the t CI of ``mean(a - b)`` decides
(:func:`paired`), with a bootstrap CI and the Wilcoxon signed-rank p beside it."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as st

from pmoloc.analysis.stats.intervals import SIGNS, describe, verdict
from pmoloc.analysis.stats.sample import ToDict, bootstrap_ci, check_choice, degenerate, pct, vector


@dataclass(frozen=True)
class Comparison(ToDict):
    """``d = a - b`` paired over seeds."""

    n: int  #: pairs with both values finite
    mean_diff: float  #: mean of d
    std_diff: float  #: sample std of d; NaN if n < 2
    ci_low: float  #: paired-t CI of mean(d): this CI decides the verdict
    ci_high: float
    boot_low: float  #: bootstrap percentile CI of mean(d) (N_BOOT resamples, BOOT_SEED)
    boot_high: float
    p_value: float  #: two-sided Wilcoxon signed-rank p; 1.0 if all d == 0; NaN if n < 2
    wins: int  #: pairs with d < 0 (a lower)
    losses: int  #: pairs with d > 0
    expect: str | None  #: claimed sign of mean(d): "less", "greater" or None
    verdict: str  #: verdict(ci_low, ci_high, expect)
    test: str  #: one line saying exactly what decided the verdict


def wilcoxon_p(d: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p of ``d``; 1.0 if all ``d == 0``, NaN if ``n < 2``."""
    if d.size < 2:
        return math.nan
    return 1.0 if np.all(d == 0) else float(st.wilcoxon(d).pvalue)


def paired(
    a: Sequence[float | None],
    b: Sequence[float | None],
    expect: str | None = None,
    confidence: float = 0.95,
) -> Comparison:
    """Compare two methods paired by seed, by the t CI of ``mean(a - b)``.

    Args:
        a, b: shape ``(S,)`` each, aligned by seed (``a[i]``, ``b[i]`` from seed ``i``). Pairs
            with a non-finite side are dropped. With ``n < 2`` the CIs are NaN (inconclusive);
            if all ``d`` are equal the CIs collapse to ``[mean_diff, mean_diff]``.
        expect: claimed sign of ``mean(a - b)``: ``"less"`` (a lower), ``"greater"`` or None.
        confidence: coverage of the t and bootstrap CIs.

    Raises:
        ValueError: for unequal lengths, non-1-D input or a bad ``expect`` / ``confidence``.
    """
    check_choice("expect", expect, SIGNS)
    x, y = vector("a", a), vector("b", b)
    if x.shape != y.shape:
        raise ValueError(f"a and b must have equal length (by seed), got {x.size} and {y.size}")
    keep = np.isfinite(x) & np.isfinite(y)
    d = (x - y)[keep]
    s = describe(d, confidence)
    boot = bootstrap_ci(d, confidence) if s.n >= 2 else (math.nan, math.nan)
    test = (
        f"paired t {pct(confidence)} CI of mean(a − b) over n = {s.n} seeds; "
        "Wilcoxon signed-rank p reported"
    )
    magnitude = float(np.max(np.abs(np.r_[x[keep], y[keep]]))) if s.n else 0.0
    why = degenerate(d, magnitude)
    word = verdict(s.ci_low, s.ci_high, expect)
    if why and word != "inconclusive":
        word, test = "inconclusive", test + f"; inconclusive: {why}"
    return Comparison(
        n=s.n,
        mean_diff=s.mean,
        std_diff=s.std,
        ci_low=s.ci_low,
        ci_high=s.ci_high,
        boot_low=boot[0],
        boot_high=boot[1],
        p_value=wilcoxon_p(d),
        wins=int(np.sum(d < 0)),
        losses=int(np.sum(d > 0)),
        expect=expect,
        verdict=word,
        test=test,
    )


def wilcoxon_min_p(n: int) -> float:
    """The smallest two-sided p the exact Wilcoxon signed-rank test can give at ``n`` nonzero
    differences: ``2 / 2**n`` (every difference of one sign); NaN if ``n < 1``. At n = 3 it
    is 0.25: such a p says the seeds agree in sign, not that the difference is significant."""
    return 2.0 / 2.0**n if n >= 1 else math.nan


def at_min_p(p_value: float, n: int) -> bool:
    """Whether ``p_value`` is the smallest the exact Wilcoxon test allows at ``n``
    (:func:`wilcoxon_min_p`; up to the rounding of a float sum, 1e-9 relative)."""
    floor = wilcoxon_min_p(n)
    return math.isfinite(p_value) and math.isfinite(floor) and p_value <= floor * (1 + 1e-9)
