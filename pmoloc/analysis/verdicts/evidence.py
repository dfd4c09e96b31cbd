"""A claim's primary test as :class:`Evidence` (an effect, its CI, a two-sided p against no
effect, a TOST p against ±SESOI), built by a t test (:func:`t_evidence`) or an exact binomial
test of a rate (:func:`rate_evidence`). What the fields mean: docs/verdicts.md."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import special as sp

from pmoloc.analysis.stats.sample import ToDict, degenerate, vector

ALPHA = 0.05  #: family-wise error rate of a claim's set of primary tests

SIDE = {"less": -1.0, "greater": 1.0}  #: a claimed sign as the sign of its effect


@dataclass(frozen=True)
class Evidence(ToDict):
    """One primary test of a claim. The effect is measured so that 0 means no effect."""

    name: str  #: what it tests, in words
    n: int  #: values used
    estimate: float  #: the effect (mean difference, mean slope, rate − threshold)
    median: float  #: the median of the per-seed values (NaN where it has none)
    ci_low: float  #: (1 − α) CI of the effect, reported
    ci_high: float
    p_value: float  #: two-sided p against no effect; NaN if the data decide nothing
    p_equivalence: float  #: TOST p against ±sesoi (max of the two one-sided p); NaN likewise
    expect: str  #: the claimed sign of the effect, "less" or "greater"
    sesoi: float  #: smallest effect size of interest (> 0), in the effect's units
    sd: float  #: the spread the power is computed from (pilot or observed std)
    null: float  #: the value the raw quantity is tested against (0, a bound, a rate threshold)
    kind: str  #: "t", "signflip" or "rate": which power function applies
    test: str  #: one line: what was computed and, if nothing decides, why

    @classmethod
    def undecided(
        cls,
        name: str,
        n: int,
        expect: str,
        sesoi: float,
        sd: float,
        null: float,
        kind: str,
        test: str,
        estimate: float = math.nan,
        median: float = math.nan,
    ) -> Evidence:
        """A test whose data decide nothing (too few values, rounding-level spread): no CI,
        no p, so it can only be *inconclusive*; ``test`` says why."""
        nan = math.nan
        return cls(
            name,
            n,
            estimate,
            median,
            nan,
            nan,
            nan,
            nan,
            expect,
            float(sesoi),
            sd,
            null,
            kind,
            test,
        )


def check_claim(expect: str, sesoi: float) -> None:
    if expect not in SIDE:
        raise ValueError(f"expect must be 'less' or 'greater', got {expect!r}")
    if not (math.isfinite(sesoi) and sesoi > 0):
        raise ValueError(f"sesoi must be a finite number > 0, got {sesoi!r}")


def finite_values(values: Sequence[float | None], name: str) -> np.ndarray:
    x = vector(name, values)
    return x[np.isfinite(x)]


def _magnitude(x: np.ndarray, magnitude: float | None) -> float:
    if magnitude is not None:
        return float(magnitude)
    return float(np.max(np.abs(x))) if x.size else 0.0


@dataclass(frozen=True)
class Sample:
    """What every per-seed test starts from: the finite values and their summary, and why
    they decide nothing (empty if they can)."""

    x: np.ndarray
    n: int
    mean: float
    median: float
    sd: float
    power_sd: float
    why: str

    def nothing(self, name: str, expect: str, sesoi: float, kind: str, line: str) -> Evidence:
        """The evidence of data that decide nothing (no CI, no p), saying why."""
        return Evidence.undecided(
            name,
            self.n,
            expect,
            sesoi,
            self.power_sd,
            0.0,
            kind,
            f"{line}; decides nothing: {self.why}",
            self.mean,
            self.median,
        )


def sample_of(
    d: Sequence[float | None],
    expect: str,
    sesoi: float,
    magnitude: float | None,
    pilot_sd: float | None,
) -> Sample:
    check_claim(expect, sesoi)
    x = finite_values(d, "d")
    n = int(x.size)
    mean = float(np.mean(x)) if n else math.nan
    median = float(np.median(x)) if n else math.nan
    sd = float(np.std(x, ddof=1)) if n > 1 else math.nan
    power_sd = sd if pilot_sd is None else float(pilot_sd)
    return Sample(x, n, mean, median, sd, power_sd, degenerate(x, _magnitude(x, magnitude)))


def t_evidence(
    name: str,
    d: Sequence[float | None],
    expect: str,
    sesoi: float,
    magnitude: float | None = None,
    pilot_sd: float | None = None,
    alpha: float = ALPHA,
) -> Evidence:
    """A one-sample t test of ``mean(d) = 0`` with its TOST against ``±sesoi``.

    Args:
        d: shape ``(S,)``: paired differences ``a - b``, ``values - bound``, or per-seed
            trend slopes (:func:`pmoloc.analysis.stats.seed_slopes`; the trend's CI is this t
            interval).
            Non-finite values are dropped.
        expect: the claimed sign of the effect.
        sesoi: smallest effect size of interest, in the units of ``d``.
        magnitude: the largest absolute value ``d`` was computed from (for the rounding-level
            test of :func:`pmoloc.analysis.stats.degenerate`); default ``max|d|``.
        pilot_sd: the spread for the power analysis; default the sample std of ``d``.
        alpha: the CI is (1 − α); the TOST p is the max of two one-sided p-values.
    """
    sample = sample_of(d, expect, sesoi, magnitude, pilot_sd)
    n, mean, median, sd, power_sd = sample.n, sample.mean, sample.median, sample.sd, sample.power_sd
    line = f"t test of the mean over n = {n}, TOST at ±{sesoi:g}"
    if sample.why:
        return sample.nothing(name, expect, sesoi, "t", line)
    se, df = sd / math.sqrt(n), n - 1
    # scipy.special's t CDF and quantile: scipy.stats.t's, without its per-call overhead
    half = float(sp.stdtrit(df, 1 - alpha / 2)) * se
    p = float(2 * sp.stdtr(df, -abs(mean) / se))
    p_eq = float(max(sp.stdtr(df, -(mean + sesoi) / se), sp.stdtr(df, (mean - sesoi) / se)))
    return Evidence(
        name,
        n,
        mean,
        median,
        mean - half,
        mean + half,
        p,
        p_eq,
        expect,
        float(sesoi),
        power_sd,
        0.0,
        "t",
        line,
    )


def rate_evidence(
    name: str,
    successes: Sequence[bool | float | None],
    threshold: float,
    expect: str,
    sesoi: float,
) -> Evidence:
    """A proportion against ``threshold``: exact binomial p, TOST, Clopper–Pearson CI.

    The effect is ``rate - threshold``; the TOST tests rate <= threshold - sesoi and rate >=
    threshold + sesoi by one-sided exact binomial tests (bounds clipped to [0, 1]).
    """
    check_claim(expect, sesoi)
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold must be in (0, 1), got {threshold!r}")
    x = vector("successes", successes)
    x = x[~np.isnan(x)]
    if not np.all((x == 0) | (x == 1)):
        raise ValueError(f"successes must be bools or 0/1 (None/NaN dropped), got {x.tolist()}")
    n, k = int(x.size), int(x.sum())
    line = f"exact binomial test of rate = {threshold:g} over n = {n}, TOST at ±{sesoi:g}"
    sd = math.sqrt(threshold * (1 - threshold))
    if n < 3:
        return Evidence.undecided(
            name,
            n,
            expect,
            sesoi,
            sd,
            float(threshold),
            "rate",
            f"{line}; decides nothing: n = {n} < 3",
        )
    lo_ci, hi_ci = _clopper_pearson(k, n, ALPHA)
    lo_b, hi_b = threshold - sesoi, threshold + sesoi
    p_lo = 0.0 if lo_b <= 0 else (1.0 if k == 0 else float(sp.bdtrc(k - 1, n, lo_b)))
    p_hi = 0.0 if hi_b >= 1 else float(sp.bdtr(k, n, hi_b))
    return Evidence(
        name,
        n,
        k / n - threshold,
        math.nan,
        lo_ci - threshold,
        hi_ci - threshold,
        binom_p(k, n, threshold),
        max(p_lo, p_hi),
        expect,
        float(sesoi),
        sd,
        float(threshold),
        "rate",
        line,
    )


def binom_p(k: int, n: int, p0: float) -> float:
    """Two-sided exact binomial p as ``scipy.stats.binomtest``: the probability of every
    outcome no more likely than ``k`` (relative slack 1e-7 for ties in the pmf)."""
    j = np.arange(n + 1)
    pmf = sp.binom(n, j) * p0**j * (1 - p0) ** (n - j)
    return float(min(1.0, np.sum(pmf[pmf <= pmf[k] * (1 + 1e-7)])))


def _clopper_pearson(k: int, n: int, alpha: float) -> tuple[float, float]:
    """Exact (1 − α) Clopper–Pearson CI of a rate from beta quantiles."""
    lo = 0.0 if k == 0 else float(sp.betaincinv(k, n - k + 1, alpha / 2))
    hi = 1.0 if k == n else float(sp.betaincinv(k + 1, n - k, 1 - alpha / 2))
    return lo, hi
