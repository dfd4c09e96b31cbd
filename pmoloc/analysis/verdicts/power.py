"""Power at the smallest effect size of interest, and the seeds a design needs for it:
t tests (noncentral t), sign-flip and Wilcoxon tests (Pitman efficiency), exact binomial
tests; :func:`seeds_needed` inverts them."""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import special as sp
from scipy import stats as st

from pmoloc.analysis.verdicts.evidence import ALPHA, SIDE, Evidence, binom_p

POWER = 0.8  #: the power a design must reach at its SESOI
MIN_SEEDS = 10  #: no figure or study runs fewer seeds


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
    rejects = [binom_p(int(k), n, threshold) < alpha for k in ks]
    return float(np.sum(st.binom.pmf(ks, n, rate)[rejects]))


def power(e: Evidence, alpha: float = ALPHA) -> float:
    """The power of ``e``'s test at an effect of ``e.sesoi`` in the claimed direction."""
    effect = SIDE[e.expect] * e.sesoi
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
