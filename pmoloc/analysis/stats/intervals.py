"""Confidence intervals of one metric over seeds, each inside the metric's range: Student t
(:func:`describe`), exact Clopper-Pearson for a rate (:func:`rate`, :func:`describe_rate`),
log-normal for a positive quantity (:func:`describe_positive`), bootstrap for a fraction
(:func:`describe_fraction`); and the word a CI gives a claimed sign (:func:`verdict`)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy import stats as st

from pmoloc.analysis.stats.sample import ToDict, bootstrap_ci, check_choice, pct, vector

SIGNS = ("less", "greater", None)  #: claimed sign of a quantity ("less" = below 0)


@dataclass(frozen=True)
class Summary(ToDict):
    """One metric over seeds, in the metric's units."""

    n: int  #: number of finite values used
    mean: float  #: their mean; NaN if n == 0
    std: float  #: sample std (ddof=1); NaN if n < 2
    ci_low: float  #: Student-t CI of the mean; NaN if n < 2; equal to mean if std == 0
    ci_high: float


def describe(values: Iterable[float | None], confidence: float = 0.95) -> Summary:
    """Mean, sample std and Student-t CI of the mean of one metric over seeds.

    Args:
        values: shape ``(S,)``, one value per seed; NaN, inf and ``None`` are dropped.
        confidence: coverage of the CI, in (0, 1).
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    x = vector("values", values)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return Summary(0, math.nan, math.nan, math.nan, math.nan)
    if np.all(x == x[0]):  # exact, without rounding noise from mean/std of identical values
        mean, std = float(x[0]), (0.0 if n > 1 else math.nan)
    else:
        mean, std = float(np.mean(x)), float(np.std(x, ddof=1))
    if n < 2:
        return Summary(n, mean, std, math.nan, math.nan)
    half = float(st.t.ppf(0.5 + confidence / 2, n - 1)) * std / math.sqrt(n)
    return Summary(n, mean, std, mean - half, mean + half)


def verdict(ci_low: float, ci_high: float, expect: str | None) -> str:
    """The verdict of a CI of a quantity whose sign is claimed.

    Args:
        ci_low, ci_high: the CI (NaN allowed).
        expect: ``"less"`` (claim: quantity < 0), ``"greater"`` (> 0) or ``None`` (no claim).

    Returns:
        With ``expect``: ``"reproduced"`` if the CI lies entirely on the claimed side of 0,
        ``"contradicted"`` if entirely on the other side, else ``"inconclusive"``. With
        ``expect=None``: the descriptive word ``"less"`` / ``"greater"`` if the CI excludes 0 on
        that side, else ``"inconclusive"``. Exclusion is strict: a CI touching 0 or with a NaN
        end is ``"inconclusive"``.
    """
    check_choice("expect", expect, SIGNS)
    side = "less" if ci_high < 0 else "greater" if ci_low > 0 else None  # NaN compares False
    if side is None:
        return "inconclusive"
    if expect is None:
        return side
    return "reproduced" if side == expect else "contradicted"


@dataclass(frozen=True)
class Rate(ToDict):
    """A proportion over seeds, e.g. the fraction of seeds that converged."""

    n: int  #: seeds with a defined outcome
    k: int  #: successes
    rate: float  #: k / n; NaN if n == 0
    ci_low: float  #: exact Clopper-Pearson CI of the rate; NaN if n == 0
    ci_high: float
    threshold: float  #: the claim is "rate > threshold"
    verdict: str  #: reproduced if ci_low > threshold, contradicted if ci_high < threshold
    test: str  #: one line saying exactly what decided the verdict


def rate(
    successes: Iterable[bool | float | None], threshold: float = 0.5, confidence: float = 0.95
) -> Rate:
    """Test ``rate > threshold`` by an exact Clopper-Pearson CI.

    Args:
        successes: shape ``(S,)`` of bools or 0/1; ``None`` and NaN are dropped.
        threshold: the claimed lower bound of the rate, in [0, 1].
        confidence: coverage of the CI.

    Raises:
        ValueError: for a value other than 0 / 1 / None / NaN, or a threshold outside [0, 1].
    """
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f"threshold must be in [0, 1], got {threshold!r}")
    x = vector("successes", successes)
    x = x[~np.isnan(x)]
    if not np.all((x == 0) | (x == 1)):
        raise ValueError(f"successes must be bools or 0/1 (None/NaN dropped), got {x.tolist()}")
    n, k = int(x.size), int(x.sum())
    lo = hi = math.nan
    if n > 0:
        ci = st.binomtest(k, n).proportion_ci(confidence_level=confidence, method="exact")
        lo, hi = float(ci.low), float(ci.high)
    word = "reproduced" if lo > threshold else "contradicted" if hi < threshold else "inconclusive"
    ci_name = f"exact Clopper-Pearson {pct(confidence)} CI"
    test = f"{ci_name} of the rate over n = {n} seeds ({k} successes) vs threshold {threshold:g}"
    return Rate(n, k, k / n if n else math.nan, lo, hi, float(threshold), word, test)


def describe_rate(values: Iterable[float | None], confidence: float = 0.95) -> Summary:
    """:func:`describe` of a 0/1 outcome per seed, its CI the exact Clopper-Pearson CI of the
    rate (inside [0, 1]; a t CI of 0/1 values is not: ``0.667 ± 0.577 [-0.77, 2.10]``).

    Args:
        values: shape ``(S,)`` of 0/1 (bools); NaN, inf and ``None`` are dropped.
        confidence: coverage of the CI.

    Raises:
        ValueError: a value other than 0 or 1.
    """
    s = describe(values, confidence)
    if s.n == 0:
        return s
    r = rate([v for v in vector("values", values) if math.isfinite(v)], 0.5, confidence)
    return dataclasses.replace(s, ci_low=r.ci_low, ci_high=r.ci_high)


def _described(
    values: Iterable[float | None], confidence: float
) -> tuple[Summary, np.ndarray | None]:
    """:func:`describe` of ``values`` and their finite values, or ``None`` in their place
    where there is no spread to put an interval on (n < 2 or all equal)."""
    s = describe(values, confidence)
    if s.n < 2 or s.std == 0:
        return s, None
    x = vector("values", values)
    return s, x[np.isfinite(x)]


def describe_positive(values: Iterable[float | None], confidence: float = 0.95) -> Summary:
    """:func:`describe` of a positive quantity (an error, a time), its CI that of the mean of a
    log-normal: the modified Cox interval ``exp(m + s²/2 ± t·sqrt(s²/n + s⁴/(2(n − 1))))``
    with ``m``, ``s`` the mean and std of ``log x`` and ``t`` Student's quantile at n − 1
    (Olsson 2005). It is positive and wider above the mean than below, as a skewed
    positive quantity's uncertainty is; a t CI of 3 compute times can reach below 0 s.

    A value <= 0 (a time of exactly 0) has no logarithm: then the percentile bootstrap CI of
    the mean (:data:`N_BOOT` resamples, :data:`BOOT_SEED`), inside ``[min, max]`` of the
    values and so never below the smallest.

    Args:
        values: shape ``(S,)``; NaN, inf and ``None`` are dropped.
        confidence: coverage of the CI.
    """
    s, x = _described(values, confidence)
    if x is None:
        return s
    if np.any(x <= 0):
        low, high = bootstrap_ci(x, confidence)
        return dataclasses.replace(s, ci_low=low, ci_high=high)
    y = np.log(x)
    m, v, n = float(np.mean(y)), float(np.var(y, ddof=1)), x.size
    half = float(st.t.ppf(0.5 + confidence / 2, n - 1)) * math.sqrt(v / n + v**2 / (2 * (n - 1)))
    return dataclasses.replace(
        s, ci_low=math.exp(m + v / 2 - half), ci_high=math.exp(m + v / 2 + half)
    )


def describe_fraction(values: Iterable[float | None], confidence: float = 0.95) -> Summary:
    """:func:`describe` of a quantity in [0, 1] per seed that is not a 0/1 outcome (a run's
    mean coverage), its CI the percentile bootstrap CI of the mean (:data:`N_BOOT`
    resamples, :data:`BOOT_SEED`): inside ``[min, max]`` of the values, so inside [0, 1],
    where a t CI of ``[0.75, 0.8, 1.0]`` reaches 1.2. At a few seeds it is narrower than a
    t CI would be: read it as a description, not a test.

    Args:
        values: shape ``(S,)``; NaN, inf and ``None`` are dropped.
        confidence: coverage of the CI.
    """
    s, x = _described(values, confidence)
    if x is None:
        return s
    low, high = bootstrap_ci(x, confidence)
    return dataclasses.replace(s, ci_low=low, ci_high=high)
