"""Statistics for judging research claims over seeds: a claim is decided by a confidence
interval excluding 0, never by a p-value alone. The rules and their error rates: docs/metrics.md
and docs/verdicts.md (multiplicity, equivalence, power: :mod:`pmoloc.analysis.verdicts`).

NaN, inf and ``None`` are dropped and ``n`` says how many values were used; arithmetic is
float64 and every resampling has a fixed seed, so every result is deterministic.
"""

from __future__ import annotations

import math

from pmoloc.analysis.stats.comparisons import Comparison, at_min_p, paired, wilcoxon_min_p
from pmoloc.analysis.stats.intervals import (
    Rate,
    Summary,
    describe,
    describe_fraction,
    describe_positive,
    describe_rate,
    rate,
    verdict,
)
from pmoloc.analysis.stats.sample import BOOT_SEED, MIN_N, N_BOOT, ROUNDING, degenerate
from pmoloc.analysis.stats.trends import Trend, seed_slopes, trend

__all__ = [
    "BOOT_SEED",
    "MIN_N",
    "N_BOOT",
    "ROUNDING",
    "Comparison",
    "Rate",
    "Summary",
    "Trend",
    "at_min_p",
    "degenerate",
    "describe",
    "describe_fraction",
    "describe_positive",
    "describe_rate",
    "fmt_ci",
    "paired",
    "rate",
    "seed_slopes",
    "trend",
    "verdict",
    "wilcoxon_min_p",
]


def fmt_ci(result: Summary | Comparison | Trend | Rate, digits: int = 2) -> str:
    """Format as ``"mean ± std [ci_low, ci_high], n = N"``, NaN pieces as ``–``.

    A :class:`Comparison` shows ``mean_diff ± std_diff``; a :class:`Trend` (``mean_slope``) or
    :class:`Rate` (``rate``) has no std and shows ``"value [ci_low, ci_high], n = N"``.
    """

    def num(v: float) -> str:
        return f"{v:.{digits}f}" if math.isfinite(v) else "–"

    if isinstance(result, Summary):
        head = f"{num(result.mean)} ± {num(result.std)}"
    elif isinstance(result, Comparison):
        head = f"{num(result.mean_diff)} ± {num(result.std_diff)}"
    elif isinstance(result, Trend):
        head = num(result.mean_slope)
    elif isinstance(result, Rate):
        head = num(result.rate)
    else:
        raise TypeError(f"fmt_ci takes a Summary, Comparison, Trend or Rate, got {type(result)}")
    return f"{head} [{num(result.ci_low)}, {num(result.ci_high)}], n = {result.n}"
