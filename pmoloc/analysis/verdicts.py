"""One verdict from several tests: multiplicity, equivalence, power, robust and censored tests.

A claim is judged on its *primary* tests, each an :class:`Evidence`: an estimate of an effect
(0 = no effect), its CI, a two-sided p against 0, a TOST p against the smallest effect size of
interest (SESOI, ``±sesoi``), the claimed direction and what its power at the SESOI was.
:func:`decide` turns a set of them into one word of :data:`WORDS` (the rule is written there,
once, with its error rate) and an *underpowered* flag; :func:`decide_all` does the same for a
claim that needs every part to hold (a conjunction, with its own error rates).

Builders of :class:`Evidence`:

* :func:`t_evidence` -- one-sample / paired differences or per-seed trend slopes (t test);
* :func:`signflip_evidence` -- the same by a sign-flip permutation test (skewed or bounded
  metrics), with a BCa bootstrap CI (:func:`bca_ci`) and the median beside the mean;
* :func:`rate_evidence` -- a proportion against a threshold (exact binomial tests).
* :func:`logrank_evidence` -- iterations to an event in two arms, censored at each run's end
  (log-rank test, Kaplan–Meier medians).

Power (:func:`t_power`, :func:`signflip_power`, :func:`rate_power`, :func:`seeds_needed`) and
censored times to an event (:func:`km_median`, :func:`logrank`) complete it.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import special as sp
from scipy import stats as st

from pmoloc.analysis.stats import BOOT_SEED, _ToDict, _vector, degenerate

#: the verdict words; "underpowered" is a flag beside them (:class:`Decision`)
WORDS = ("reproduced", "contradicted", "mixed", "equivalent", "inconclusive")
ALPHA = 0.05  #: family-wise error rate of a claim's set of primary tests
POWER = 0.8  #: the power a design must reach at its SESOI
MIN_SEEDS = 10  #: no figure or study runs fewer seeds
EXACT_MAX_N = 16  #: sign-flip tests enumerate all 2**n sign patterns up to this n
N_FLIPS = 20_000  #: Monte-Carlo sign patterns beyond it (seeded: FLIP_SEED)
FLIP_SEED = 20240612
N_RESAMPLES = 9999  #: bootstrap resamples of :func:`bca_ci` (seeded: BOOT_SEED)
_SIDE = {"less": -1.0, "greater": 1.0}


def holm(p_values: Sequence[float] | np.ndarray) -> np.ndarray:
    """Holm–Bonferroni adjusted p-values, in the input order (along the last axis).

    ``adjusted[(i)] = max_{j <= i} min(1, (m - j + 1) p_(j))`` over the ascending order; a test
    is rejected at family-wise level α iff its adjusted p < α (Holm 1979), under any
    dependence between the tests. NaN p-values (tests that decide nothing) count in ``m``, as
    p = 1, and stay NaN. A 2-D input ``(S, m)`` adjusts each row (S families of m tests).
    """
    p = np.asarray(p_values, dtype=float)
    if p.ndim not in (1, 2):
        raise ValueError(f"p_values must be 1-D (or 2-D: rows of families), got shape {p.shape}")
    q = np.where(np.isnan(p), 1.0, p)
    if np.any((q < 0) | (q > 1)):
        raise ValueError(f"p-values must be in [0, 1], got {p.tolist()}")
    m = q.shape[-1]
    order = np.argsort(q, axis=-1, kind="stable")
    ranked = np.take_along_axis(q, order, axis=-1)
    stepped = np.maximum.accumulate(np.minimum(1.0, (m - np.arange(m)) * ranked), axis=-1)
    out = np.empty_like(q)
    np.put_along_axis(out, order, stepped, axis=-1)
    out[np.isnan(p)] = math.nan
    return out


@dataclass(frozen=True)
class Evidence(_ToDict):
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


def _check_claim(expect: str, sesoi: float) -> None:
    if expect not in _SIDE:
        raise ValueError(f"expect must be 'less' or 'greater', got {expect!r}")
    if not (math.isfinite(sesoi) and sesoi > 0):
        raise ValueError(f"sesoi must be a finite number > 0, got {sesoi!r}")


def _finite(values: Sequence[float | None], name: str) -> np.ndarray:
    x = _vector(name, values)
    return x[np.isfinite(x)]


def _magnitude(x: np.ndarray, magnitude: float | None) -> float:
    if magnitude is not None:
        return float(magnitude)
    return float(np.max(np.abs(x))) if x.size else 0.0


@dataclass(frozen=True)
class _Sample:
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
        nan = math.nan
        return Evidence(name, self.n, self.mean, self.median, nan, nan, nan, nan, expect,
                        float(sesoi), self.power_sd, 0.0, kind,
                        f"{line}; decides nothing: {self.why}")  # fmt: skip


def _sample(
    d: Sequence[float | None], expect: str, sesoi: float, magnitude: float | None,
    pilot_sd: float | None,
) -> _Sample:  # fmt: skip
    _check_claim(expect, sesoi)
    x = _finite(d, "d")
    n = int(x.size)
    mean = float(np.mean(x)) if n else math.nan
    median = float(np.median(x)) if n else math.nan
    sd = float(np.std(x, ddof=1)) if n > 1 else math.nan
    power_sd = sd if pilot_sd is None else float(pilot_sd)
    return _Sample(x, n, mean, median, sd, power_sd, degenerate(x, _magnitude(x, magnitude)))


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
    sample = _sample(d, expect, sesoi, magnitude, pilot_sd)
    n, mean, median, sd, power_sd = sample.n, sample.mean, sample.median, sample.sd, sample.power_sd
    line = f"t test of the mean over n = {n}, TOST at ±{sesoi:g}"
    if sample.why:
        return sample.nothing(name, expect, sesoi, "t", line)
    se, df = sd / math.sqrt(n), n - 1
    # scipy.special's t CDF and quantile: scipy.stats.t's, without its per-call overhead
    half = float(sp.stdtrit(df, 1 - alpha / 2)) * se
    p = float(2 * sp.stdtr(df, -abs(mean) / se))
    p_eq = float(max(sp.stdtr(df, -(mean + sesoi) / se), sp.stdtr(df, (mean - sesoi) / se)))
    return Evidence(name, n, mean, median, mean - half, mean + half, p, p_eq, expect,
                    float(sesoi), power_sd, 0.0, "t", line)  # fmt: skip


# ---------------------------------------------------------------- sign-flip and bootstrap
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
    x = _finite(d, "d") - shift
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
    x = _finite(values, "values")
    if degenerate(x, float(np.max(np.abs(x))) if x.size else 0.0):
        return math.nan, math.nan
    res = st.bootstrap((x,), np.mean, confidence_level=confidence, method="BCa",
                       n_resamples=N_RESAMPLES, rng=np.random.default_rng(BOOT_SEED))  # fmt: skip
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
    sample = _sample(d, expect, sesoi, magnitude, pilot_sd)
    x, n, mean, median, power_sd = sample.x, sample.n, sample.mean, sample.median, sample.power_sd
    how = "exact" if n <= EXACT_MAX_N else f"{N_FLIPS} seeded Monte-Carlo"
    line = f"{how} sign-flip test of the mean over n = {n}, TOST at ±{sesoi:g}, BCa CI"
    if sample.why:
        return sample.nothing(name, expect, sesoi, "signflip", line)
    lo, hi = bca_ci(x, 1 - alpha)
    p = signflip_p(x)
    p_eq = max(signflip_p(x, "greater", -sesoi), signflip_p(x, "less", sesoi))
    return Evidence(name, n, mean, median, lo, hi, p, p_eq, expect, float(sesoi), power_sd,
                    0.0, "signflip", line)  # fmt: skip


def rate_evidence(
    name: str, successes: Sequence[bool | float | None], threshold: float, expect: str,
    sesoi: float,
) -> Evidence:  # fmt: skip
    """A proportion against ``threshold``: exact binomial p, TOST, Clopper–Pearson CI.

    The effect is ``rate - threshold``; the TOST tests rate <= threshold - sesoi and rate >=
    threshold + sesoi by one-sided exact binomial tests (bounds clipped to [0, 1]).
    """
    _check_claim(expect, sesoi)
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold must be in (0, 1), got {threshold!r}")
    x = _vector("successes", successes)
    x = x[~np.isnan(x)]
    if not np.all((x == 0) | (x == 1)):
        raise ValueError(f"successes must be bools or 0/1 (None/NaN dropped), got {x.tolist()}")
    n, k = int(x.size), int(x.sum())
    line = f"exact binomial test of rate = {threshold:g} over n = {n}, TOST at ±{sesoi:g}"
    sd = math.sqrt(threshold * (1 - threshold))
    if n < 3:
        return Evidence(
            name,
            n,
            math.nan,
            math.nan,
            math.nan,
            math.nan,
            math.nan,
            math.nan,
            expect,
            float(sesoi),
            sd,
            float(threshold),
            "rate",
            f"{line}; decides nothing: n = {n} < 3",
        )
    lo_ci, hi_ci = _clopper_pearson(k, n, ALPHA)
    lo_b, hi_b = threshold - sesoi, threshold + sesoi
    p_lo = 0.0 if lo_b <= 0 else (1.0 if k == 0 else float(sp.bdtrc(k - 1, n, lo_b)))
    p_hi = 0.0 if hi_b >= 1 else float(sp.bdtr(k, n, hi_b))
    return Evidence(name, n, k / n - threshold, math.nan, lo_ci - threshold,
                    hi_ci - threshold, _binom_p(k, n, threshold), max(p_lo, p_hi), expect,
                    float(sesoi), sd, float(threshold), "rate", line)  # fmt: skip


def _binom_p(k: int, n: int, p0: float) -> float:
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


# ---------------------------------------------------------------- power
def _nct_cdf(df: float, nc: float, x: float) -> float:
    """CDF of the noncentral t (``scipy.special.nctdtr``: ``scipy.stats.nct.cdf`` without the
    distribution object's per-call overhead); where the ufunc returns NaN far in a tail, the
    mirror image ``P(T_nc <= x) = 1 - P(T_-nc <= -x)``."""
    v = float(sp.nctdtr(df, nc, x))
    return v if math.isfinite(v) else 1.0 - float(sp.nctdtr(df, -nc, -x))


def _nct_two_sided(c: float, df: float, nc: float) -> float:
    """P(|T| > c) for T noncentral t with ``df`` degrees of freedom and noncentrality ``nc``."""
    return 1.0 - _nct_cdf(df, nc, c) + _nct_cdf(df, nc, -c)


def t_power(
    effect: float, sd: float, n: int, alpha: float = ALPHA, alternative: str = "two-sided"
) -> float:
    """Power of the one-sample / paired t test at a true mean ``effect`` (noncentral t).

    ``"two-sided"``: P(|T| > t_{1-α/2}); ``"greater"`` / ``"less"``: one-sided at α (for a
    mean against a bound). NaN for ``n < 2`` or a non-positive or non-finite ``sd``.
    """
    if n < 2 or not (math.isfinite(sd) and sd > 0):
        return math.nan
    df, nc = n - 1, effect * math.sqrt(n) / sd
    if alternative == "two-sided":
        return _nct_two_sided(float(sp.stdtrit(df, 1 - alpha / 2)), df, nc)
    c = float(sp.stdtrit(df, 1 - alpha))
    if alternative == "greater":
        return 1.0 - _nct_cdf(df, nc, c)
    if alternative == "less":
        return _nct_cdf(df, nc, -c)
    raise ValueError(f"alternative must be two-sided, greater or less, got {alternative!r}")


def signflip_power(
    effect: float, sd: float, n: int, alpha: float = ALPHA, efficiency: float = 1.0
) -> float:
    """Power of a two-sided sign-flip (``efficiency=1``) or Wilcoxon (``3/pi``) test.

    The t power at ``efficiency * n`` seeds (Pitman asymptotic relative efficiency against the
    t test for normal data: 1 for the sign-flip test of the mean, 3/π for Wilcoxon's), and 0
    where no outcome can reach α: the smallest two-sided p of ``n`` values is ``2 / 2**n``
    (0.0625 at n = 5).
    """
    if math.ldexp(2.0, -n) >= alpha:  # 2 / 2**n without overflow at large n
        return 0.0
    if n < 2 or not (math.isfinite(sd) and sd > 0):
        return math.nan
    df, nc = n - 1, effect * math.sqrt(efficiency * n) / sd
    return _nct_two_sided(float(sp.stdtrit(df, 1 - alpha / 2)), df, nc)


@functools.lru_cache(maxsize=4096)  # a design's (rate, threshold, n, α) recur across claims
def rate_power(rate: float, threshold: float, n: int, alpha: float = ALPHA) -> float:
    """Exact power of the two-sided binomial test of ``threshold`` at a true ``rate``."""
    ks = np.arange(n + 1)
    rejects = [_binom_p(int(k), n, threshold) < alpha for k in ks]
    return float(np.sum(st.binom.pmf(ks, n, rate)[rejects]))


def power(e: Evidence, alpha: float = ALPHA) -> float:
    """The power of ``e``'s test at an effect of ``e.sesoi`` in the claimed direction."""
    effect = _SIDE[e.expect] * e.sesoi
    if e.kind == "t":
        return t_power(effect, e.sd, e.n, alpha)
    if e.kind == "signflip":
        return signflip_power(effect, e.sd, e.n, alpha)
    return rate_power(min(1.0, max(0.0, e.null + effect)), e.null, e.n, alpha)


def seeds_needed(
    sesoi: float,
    pilot_sd: float,
    target: float = POWER,
    alpha: float = ALPHA,
    test: str = "t",
    minimum: int = MIN_SEEDS,
    maximum: int = 10_000,
) -> int:
    """Seeds for ``target`` power at an effect of ``sesoi`` given a pilot std, at least
    ``minimum``.

    Args:
        test: ``"t"`` (paired / one-sample t), ``"signflip"`` or ``"wilcoxon"``
            (:func:`signflip_power`).
        alpha: the level the test faces: α / m for the first Holm step of m tests.

    Raises:
        ValueError: if even ``maximum`` seeds do not reach ``target`` or the input is bad.
    """
    if not (sesoi > 0 and math.isfinite(pilot_sd) and pilot_sd > 0):
        raise ValueError(f"sesoi and pilot_sd must be > 0, got {sesoi!r}, {pilot_sd!r}")
    fns = {
        "t": lambda n: t_power(sesoi, pilot_sd, n, alpha),
        "signflip": lambda n: signflip_power(sesoi, pilot_sd, n, alpha),
        "wilcoxon": lambda n: signflip_power(sesoi, pilot_sd, n, alpha, 3 / math.pi),
    }
    if test not in fns:
        raise ValueError(f"test must be one of {tuple(fns)}, got {test!r}")
    fn, lo, hi = fns[test], 2, max(int(minimum), 2)
    while not fn(hi) >= target:  # power grows with n: double, then bisect
        lo, hi = hi, hi * 2
        if hi > maximum:
            raise ValueError(f"{test} test needs more than {maximum} seeds for power {target}")
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if fn(mid) >= target else (mid, hi)
    return max(int(minimum), hi if fn(lo) < target else lo)


# ---------------------------------------------------------------- the combined verdict
@dataclass(frozen=True)
class Decision(_ToDict):
    """A claim's verdict from its primary tests."""

    verdict: str  #: one of WORDS
    underpowered: bool  #: some test's power at its SESOI (level α / m) is below POWER
    raw_p: tuple[float, ...]  #: each test's two-sided p, in input order
    adjusted_p: tuple[float, ...]  #: Holm-adjusted
    roles: tuple[str, ...]  #: "for", "against", "negligible", "equivalent" or "open"
    power: tuple[float, ...]  #: each test's power at its SESOI at level α / m
    alpha: float
    rule: str  #: the rule, in one line


ROLES = ("open", "for", "against", "negligible", "equivalent")  #: a test's part in a verdict


def verdict_words(
    p_values: Sequence[float] | np.ndarray,
    p_equivalence: Sequence[float] | np.ndarray,
    estimates: Sequence[float] | np.ndarray,
    expect: Sequence[str],
    alpha: float = ALPHA,
) -> tuple[np.ndarray, np.ndarray]:
    """The rule of :func:`decide` on arrays: ``(words, roles)`` of S families of m tests.

    Args:
        p_values, p_equivalence, estimates: shape ``(m,)`` (one family) or ``(S, m)``.
        expect: shape ``(m,)``, each test's claimed sign ("less" / "greater").

    Returns:
        ``words`` of shape ``()`` or ``(S,)`` (of :data:`WORDS`) and ``roles`` of the input's
        shape (of :data:`ROLES`).
    """
    p = np.asarray(p_values, dtype=float)
    p_eq = np.asarray(p_equivalence, dtype=float)
    est = np.asarray(estimates, dtype=float)
    if not p.shape == p_eq.shape == est.shape or p.shape[-1:] != (len(expect),):
        raise ValueError(f"shapes differ: p {p.shape}, p_equivalence {p_eq.shape}, "
                         f"estimates {est.shape}, expect ({len(expect)},)")  # fmt: skip
    for e in expect:
        _check_claim(e, 1.0)
    sides = np.array([_SIDE[e] for e in expect])
    survives = holm(p) < alpha  # NaN compares False
    small = p_eq < alpha
    claimed = np.sign(est) == sides
    role = np.where(survives,
                    np.where(small, 3, np.where(claimed, 1, 2)),
                    np.where(small, 4, 0))  # fmt: skip
    has_for, has_against = np.any(role == 1, axis=-1), np.any(role == 2, axis=-1)
    all_small = np.all(role >= 3, axis=-1)
    word = np.select([has_for & has_against, has_for, has_against, all_small], [2, 0, 1, 3], 4)
    return np.asarray(WORDS)[word], np.asarray(ROLES)[role]


def decide(evidence: Sequence[Evidence], alpha: float = ALPHA, target: float = POWER) -> Decision:
    """The verdict of a claim made of ``m`` primary tests, controlling errors at ``alpha``.

    Each test's two-sided p against no effect is Holm-adjusted over the ``m`` tests. A test
    *survives* if its adjusted p < α, and is *negligible* if its TOST p < α (its (1 − 2α) CI
    lies inside ±SESOI). Its role: ``for`` (survives, estimate on the claimed side, not
    negligible), ``against`` (survives on the other side, not negligible), ``negligible``
    (survives but shown smaller than the SESOI), ``equivalent`` (does not survive, TOST p < α)
    or ``open``. The verdict:

    * **mixed** -- some test for and some against;
    * **reproduced** -- some for, none against; **contradicted** -- some against, none for;
    * **equivalent** -- every test negligible or equivalent: all effects within ±SESOI;
    * **inconclusive** -- otherwise (including tests that decide nothing: NaN p).

    An effect significant against 0 whose (1 − 2α) CI lies inside ±SESOI is smaller than the
    smallest effect of interest: it never reproduces or contradicts (it is ``negligible``).
    One significant with a CI reaching past the SESOI counts for (or against) the claim.

    Error rates (valid under any dependence between the tests): when no effect exists (all
    true effects 0), P(reproduced, contradicted or mixed) <= α, Holm's family-wise error rate,
    and P(reproduced) <= α (≈ α/2 for symmetric tests). When some true effect lies outside
    ±SESOI, P(equivalent) <= α: each TOST is a level-α test and "every effect is within
    ±SESOI" is an intersection-union claim (Berger 1982), so no adjustment is needed.

    The *underpowered* flag is set when some test's power at an effect of its SESOI, at level
    α / m (Holm's first, strictest step), is below ``target``: a verdict that is not
    reproduced or contradicted may then be the design's, not the data's.

    Raises:
        ValueError: for an empty set.
    """
    ev = list(evidence)
    if not ev:
        raise ValueError("decide needs at least one primary test, got none")
    raw = np.array([e.p_value for e in ev], dtype=float)
    words, roles = verdict_words(raw, [e.p_equivalence for e in ev], [e.estimate for e in ev],
                                 [e.expect for e in ev], alpha)  # fmt: skip
    adj = holm(raw)
    word, roles = str(words), tuple(str(r) for r in roles)
    powers = tuple(power(e, alpha / len(ev)) for e in ev)
    weak = any(not p >= target for p in powers)  # NaN power (no spread known) is weak
    rule = (f"Holm over {len(ev)} primary test(s) at family-wise α = {alpha:g}; TOST at each "
            f"SESOI; power at the SESOI at α/{len(ev)}")  # fmt: skip
    return Decision(word, weak, tuple(float(p) for p in raw), tuple(float(q) for q in adj),
                    tuple(roles), powers, float(alpha), rule)  # fmt: skip


# ---------------------------------------------------------------- censored times to an event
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
class Median(_ToDict):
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
    return Median(len(data), len(data) - int(data.num_censored()),
                  _first_at_or_below(t, s, 0.5), _first_at_or_below(t, lo, 0.5),
                  _first_at_or_below(t, hi, 0.5))  # fmt: skip


@dataclass(frozen=True)
class LogRank(_ToDict):
    """The log-rank test of two arms' times to the event."""

    statistic: float  #: z = (O_a - E_a) / sqrt(V); z < 0: ``a`` has fewer events than expected
    p_value: float  #: two-sided
    median_a: Median
    median_b: Median


def logrank(a: st.CensoredData, b: st.CensoredData, alpha: float = ALPHA) -> LogRank:
    """``scipy.stats.logrank`` of two arms, with their Kaplan–Meier medians."""
    res = st.logrank(a, b)
    return LogRank(float(res.statistic), float(res.pvalue), km_median(a, alpha),
                   km_median(b, alpha))  # fmt: skip


def decide_all(
    evidence: Sequence[Evidence], alpha: float = ALPHA, target: float = POWER
) -> Decision:
    """The verdict of a claim that holds only if *every* one of its ``m`` parts holds.

    "Settles in < 2 s and overshoots < 5 %", "every design converges": a conjunction. Each
    part is tested at level α itself (no Holm step for the claim's side), because the claim
    is an intersection of the parts' alternatives: an intersection-union test (Berger 1982).
    A part's role:

    * ``for`` -- its raw two-sided p < α on the claimed side and not shown negligible;
    * ``against`` -- its Holm-adjusted p < α on the other side and not shown negligible;
    * ``negligible`` (p < α but TOST p < α), ``equivalent`` (TOST p < α only), else ``open``.

    The verdict: **contradicted** if some part is against (one failed part is enough);
    **reproduced** if every part is for; **equivalent** if every part is negligible or
    equivalent; **inconclusive** otherwise. *mixed* does not arise: a part against the claim
    defeats a conjunction whatever the others show.

    Error rates (under any dependence between the parts): when some part's true effect is 0
    or on the other side, P(reproduced) <= α/2 (that part's one-sided rejection alone has
    probability <= α/2); when no true effect is on the other side, P(contradicted) <= α
    (Holm's family-wise error rate over the "against" rejections); when some true effect lies
    outside ±SESOI, P(equivalent) <= α (intersection-union over the TOSTs).

    The *underpowered* flag: some part's power at its SESOI, at level α, is below ``target``
    (the power to reproduce the conjunction is at most the smallest part's).

    Raises:
        ValueError: for an empty set.
    """
    ev = list(evidence)
    if not ev:
        raise ValueError("decide_all needs at least one part, got none")
    for e in ev:
        _check_claim(e.expect, e.sesoi)
    raw = np.array([e.p_value for e in ev], dtype=float)
    adj = holm(raw)
    small = np.array([e.p_equivalence for e in ev], dtype=float) < alpha
    claimed = np.array([np.sign(e.estimate) == _SIDE[e.expect] for e in ev])
    sig = raw < alpha
    role = np.where(sig & claimed & ~small, 1,
                    np.where((adj < alpha) & ~claimed & ~small, 2,
                             np.where(small, np.where(sig, 3, 4), 0)))  # fmt: skip
    if np.any(role == 2):
        word = "contradicted"
    elif np.all(role == 1):
        word = "reproduced"
    elif np.all(role >= 3):
        word = "equivalent"
    else:
        word = "inconclusive"
    powers = tuple(power(e, alpha) for e in ev)
    weak = any(not p >= target for p in powers)
    rule = (f"conjunction of {len(ev)} part(s): every part at α = {alpha:g} for the claim "
            "(intersection-union), Holm for a part against it; TOST at each SESOI; power at "
            f"the SESOI at α = {alpha:g}")  # fmt: skip
    return Decision(word, weak, tuple(float(p) for p in raw), tuple(float(q) for q in adj),
                    tuple(str(ROLES[r]) for r in role), powers, float(alpha), rule)  # fmt: skip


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
    _check_claim(expect, sesoi)
    a, b = censored(events_a, lengths_a), censored(events_b, lengths_b)
    na, nb = len(lengths_a), len(lengths_b)
    n_events = (na - int(a.num_censored())) + (nb - int(b.num_censored())) if na and nb else 0
    horizon = int(min([*lengths_a, *lengths_b], default=0))

    def capped(events: Sequence[int | None], lengths: Sequence[int]) -> np.ndarray:
        return np.array([min(m if k is None else k + 1, horizon)
                         for k, m in zip(events, lengths, strict=True)], dtype=float)  # fmt: skip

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
        return Evidence(name, na + nb, math.nan, math.nan, math.nan, math.nan, math.nan,
                        math.nan, expect, float(sesoi), sd, 0.0, "t",
                        f"{line}; decides nothing: {why}")  # fmt: skip
    lr = logrank(a, b, alpha)
    est = restricted_mean(a, horizon) - restricted_mean(b, horizon)
    ma, mb = lr.median_a, lr.median_b
    km = (f"; Kaplan–Meier medians {ma.median:g} [{ma.ci_low:g}, {ma.ci_high:g}] vs "
          f"{mb.median:g} [{mb.ci_low:g}, {mb.ci_high:g}] iterations ({ma.events}/{ma.n} and "
          f"{mb.events}/{mb.n} reached it); effect: restricted mean difference over the first "
          f"{horizon} iterations")  # fmt: skip
    p = lr.p_value if math.isfinite(lr.p_value) else math.nan
    return Evidence(name, na + nb, float(est), float(ma.median - mb.median)
                    if math.isfinite(ma.median - mb.median) else math.nan, math.nan, math.nan,
                    p, math.nan, expect, float(sesoi), sd, 0.0, "t", line + km)  # fmt: skip
