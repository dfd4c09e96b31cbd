"""Resampling tests for skewed or bounded metrics: the sign-flip permutation test
(:func:`signflip_p`, exact up to :data:`EXACT_MAX_N` values), the BCa bootstrap CI
(:func:`bca_ci`) and the :class:`~pmoloc.analysis.verdicts.evidence.Evidence` they make
(:func:`signflip_evidence`)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import stats as st

from pmoloc.analysis.stats.sample import BOOT_SEED, degenerate
from pmoloc.analysis.verdicts.evidence import ALPHA, Evidence, finite_values, sample_of

EXACT_MAX_N = 16  #: sign-flip tests enumerate all 2**n sign patterns up to this n
N_FLIPS = 20_000  #: Monte-Carlo sign patterns beyond it (seeded: FLIP_SEED)
FLIP_SEED = 20240612
N_RESAMPLES = 9999  #: bootstrap resamples of :func:`bca_ci` (seeded: BOOT_SEED)


def _flip_sums(d: np.ndarray) -> tuple[np.ndarray, bool]:
    """Sums of ``d`` under every sign pattern (n <= EXACT_MAX_N) or N_FLIPS seeded ones."""
    n = d.size
    if n <= EXACT_MAX_N:
        signs = 1.0 - 2.0 * ((np.arange(2**n)[:, None] >> np.arange(n)) & 1)
        return signs @ d, True
    signs = np.random.default_rng(FLIP_SEED).choice([-1.0, 1.0], size=(N_FLIPS, n))
    return signs @ d, False


def signflip_p(d: Sequence[float], alternative: str = "two-sided", shift: float = 0.0) -> float:
    """Sign-flip permutation p of ``mean(d) = shift`` (exchangeable signs of ``d - shift``).

    Exact over all ``2**n`` sign patterns for ``n <= EXACT_MAX_N``; beyond, ``(1 + k) / (1 +
    N_FLIPS)`` over seeded random patterns (a valid p, Phipson & Smyth 2010). Valid when the
    differences are symmetric about ``shift`` under the null (paired arms exchangeable).

    Args:
        alternative: "two-sided", "greater" (mean > shift) or "less".
    """
    x = finite_values(d, "d") - shift
    if x.size == 0:
        return math.nan
    sums, exact = _flip_sums(x)
    obs = float(np.sum(x))
    tol = 16 * np.finfo(float).eps * float(np.sum(np.abs(x)))  # equal sums up to rounding
    if alternative == "two-sided":
        k = int(np.sum(np.abs(sums) >= abs(obs) - tol))
    elif alternative == "greater":
        k = int(np.sum(sums >= obs - tol))
    elif alternative == "less":
        k = int(np.sum(sums <= obs + tol))
    else:
        raise ValueError(f"alternative must be two-sided, greater or less, got {alternative!r}")
    return k / sums.size if exact else (k + 1) / (sums.size + 1)


def bca_ci(values: Sequence[float], confidence: float = 1 - ALPHA) -> tuple[float, float]:
    """BCa bootstrap CI of the mean (``scipy.stats.bootstrap``, N_RESAMPLES, BOOT_SEED).

    Second-order accurate for skewed data, where a t or percentile interval is not; NaN for
    fewer than MIN_N values or zero spread (the jackknife acceleration is undefined).
    """
    x = finite_values(values, "values")
    if degenerate(x, float(np.max(np.abs(x))) if x.size else 0.0):
        return math.nan, math.nan
    res = st.bootstrap(
        (x,),
        np.mean,
        confidence_level=confidence,
        method="BCa",
        n_resamples=N_RESAMPLES,
        rng=np.random.default_rng(BOOT_SEED),
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def signflip_evidence(
    name: str,
    d: Sequence[float | None],
    expect: str,
    sesoi: float,
    magnitude: float | None = None,
    pilot_sd: float | None = None,
    alpha: float = ALPHA,
) -> Evidence:
    """Like :func:`t_evidence`, decided by sign-flip tests, for skewed or bounded metrics.

    p: the two-sided sign-flip p of ``mean(d) = 0``; TOST: the larger of the one-sided
    sign-flip p-values of ``mean(d) <= -sesoi`` and ``mean(d) >= sesoi``; the reported CI is
    the BCa (1 − α) bootstrap interval, the median is beside the mean.
    """
    sample = sample_of(d, expect, sesoi, magnitude, pilot_sd)
    x, n, mean, median, power_sd = sample.x, sample.n, sample.mean, sample.median, sample.power_sd
    how = "exact" if n <= EXACT_MAX_N else f"{N_FLIPS} seeded Monte-Carlo"
    line = f"{how} sign-flip test of the mean over n = {n}, TOST at ±{sesoi:g}, BCa CI"
    if sample.why:
        return sample.nothing(name, expect, sesoi, "signflip", line)
    lo, hi = bca_ci(x, 1 - alpha)
    p = signflip_p(x)
    p_eq = max(signflip_p(x, "greater", -sesoi), signflip_p(x, "less", sesoi))
    return Evidence(
        name,
        n,
        mean,
        median,
        lo,
        hi,
        p,
        p_eq,
        expect,
        float(sesoi),
        power_sd,
        0.0,
        "signflip",
        line,
    )
