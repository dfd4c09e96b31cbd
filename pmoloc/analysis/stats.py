"""Statistics for judging research claims over seeds.

A claim is decided by a confidence interval (CI) excluding 0, never by a p-value alone:

* :func:`describe` -- mean, sample std and Student-t CI of one metric over seeds;
* :func:`paired` / :func:`one_sample` -- ``a - b`` paired by seed (or ``values - bound``);
* :func:`trend` -- a monotone trend of a metric over a parameter, paired by seed;
* :func:`rate` -- a proportion over seeds (e.g. "converged"), exact Clopper-Pearson CI;
* :func:`verdict` / :func:`combine` -- the words of :data:`VERDICTS`;
* :func:`degenerate` -- data that decide nothing (``n < 3`` or rounding-level spread).

Multiplicity control, equivalence, power, robust deciders and censored data are in
:mod:`pmoloc.analysis.verdicts`.

NaN, inf and ``None`` are dropped and ``n`` says how many values were used. Arithmetic is
float64 and the bootstrap has a fixed seed, so every result is deterministic. ``to_dict``
returns plain ints / floats / strings with ``None`` for NaN (strict JSON).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as st

VERDICTS = ("reproduced", "contradicted", "inconclusive")
N_BOOT = 10_000  #: bootstrap resamples in :func:`paired`
BOOT_SEED = 20240611  #: fixed bootstrap seed
_SIGNS = ("less", "greater", None)  #: claimed sign of a quantity ("less" = below 0)
_TRENDS = {"increasing": "greater", "decreasing": "less", None: None}  #: trend -> slope sign
_DESCRIPTIVE = ("less", "greater", "increasing", "decreasing")  #: verdict words of expect=None
MIN_N = 3  #: fewer values than this decide nothing (the spread itself is not estimated)
#: A spread below ``ROUNDING * eps * magnitude`` is rounding, not variation: two float64
#: metrics of magnitude m computed along different paths differ by a few eps * m per
#: operation, and numpy's pairwise sums over thousands of samples add ~log2(T) eps * m; 128
#: covers that with margin while any spread a measurement can resolve stays far above it.
ROUNDING = 128


def _plain(value: object) -> object:
    """One field as strict-JSON-friendly Python: non-finite float -> None, tuple -> list."""
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class _ToDict:
    def to_dict(self) -> dict:
        """The fields as plain ints, floats, strings, lists and ``None`` (for NaN)."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}


def _vector(name: str, values: Iterable[float | None]) -> np.ndarray:
    """``values`` as a 1-D float64 array (``None`` -> NaN), or ``ValueError`` naming it."""
    arr = np.asarray(values if isinstance(values, np.ndarray) else list(values), dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D (one value per seed), got shape {arr.shape}")
    return arr


def _check(name: str, value: object, allowed: Iterable[object]) -> None:
    allowed = tuple(allowed)
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


def _pct(confidence: float) -> str:
    return f"{100 * confidence:g} %"


@dataclass(frozen=True)
class Summary(_ToDict):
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
    x = _vector("values", values)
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


def degenerate(d: np.ndarray, magnitude: float) -> str:
    """Why ``d`` (finite, shape ``(n,)``) cannot decide a claim, or ``""`` if it can.

    ``n < MIN_N``, or a sample std at or below ``ROUNDING * eps * magnitude`` (``magnitude``:
    the largest absolute value the differences were computed from). A t interval of such data
    has width ~0 and would turn rounding into certainty.
    """
    if d.size < MIN_N:
        return f"n = {d.size} < {MIN_N}"
    floor = ROUNDING * np.finfo(float).eps * max(float(magnitude), float(np.max(np.abs(d))))
    if float(np.std(d, ddof=1)) <= floor:
        return f"spread at rounding level (std ≤ {floor:.2g})"
    return ""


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
    _check("expect", expect, _SIGNS)
    side = "less" if ci_high < 0 else "greater" if ci_low > 0 else None  # NaN compares False
    if side is None:
        return "inconclusive"
    if expect is None:
        return side
    return "reproduced" if side == expect else "contradicted"


@dataclass(frozen=True)
class Comparison(_ToDict):
    """``d = a - b`` paired over seeds (``values - bound`` for :func:`one_sample`)."""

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


def _bootstrap(d: np.ndarray, confidence: float) -> tuple[float, float]:
    """Percentile bootstrap CI of ``mean(d)``, ``d`` of shape ``(n,)``, ``n >= 2``."""
    if np.all(d == d[0]):
        return float(d[0]), float(d[0])
    rng = np.random.default_rng(BOOT_SEED)
    means = d[rng.integers(0, d.size, size=(N_BOOT, d.size))].mean(axis=1)
    lo, hi = np.percentile(means, [50 * (1 - confidence), 50 * (1 + confidence)])
    return float(lo), float(hi)


def _wilcoxon(d: np.ndarray) -> float:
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
    _check("expect", expect, _SIGNS)
    x, y = _vector("a", a), _vector("b", b)
    if x.shape != y.shape:
        raise ValueError(f"a and b must have equal length (by seed), got {x.size} and {y.size}")
    keep = np.isfinite(x) & np.isfinite(y)
    d = (x - y)[keep]
    s = describe(d, confidence)
    boot = _bootstrap(d, confidence) if s.n >= 2 else (math.nan, math.nan)
    test = (
        f"paired t {_pct(confidence)} CI of mean(a − b) over n = {s.n} seeds; "
        "Wilcoxon signed-rank p reported"
    )
    magnitude = float(np.max(np.abs(np.r_[x[keep], y[keep]]))) if s.n else 0.0
    why = degenerate(d, magnitude)
    word = verdict(s.ci_low, s.ci_high, expect)
    if why and word != "inconclusive":
        word, test = "inconclusive", test + f"; inconclusive: {why}"
    return Comparison(
        n=s.n, mean_diff=s.mean, std_diff=s.std, ci_low=s.ci_low, ci_high=s.ci_high,
        boot_low=boot[0], boot_high=boot[1], p_value=_wilcoxon(d),
        wins=int(np.sum(d < 0)), losses=int(np.sum(d > 0)), expect=expect,
        verdict=word, test=test,
    )  # fmt: skip


def one_sample(
    values: Sequence[float | None], bound: float, expect: str, confidence: float = 0.95
) -> Comparison:
    """Test ``mean(values) < bound`` (``expect="less"``) or ``> bound`` (``"greater"``).

    Same as ``paired(values, [bound] * S, expect)``: the fields describe ``values - bound``
    (``wins`` counts values below the bound); only the ``test`` line differs.
    """
    _check("expect", expect, ("less", "greater"))
    if not math.isfinite(bound):
        raise ValueError(f"bound must be finite, got {bound!r}")
    x = _vector("values", values)
    c = paired(x, np.full(x.shape, float(bound)), expect, confidence)
    test = (
        f"one-sample t {_pct(confidence)} CI of mean − bound (bound = {bound:g}) over "
        f"n = {c.n} seeds; Wilcoxon signed-rank p reported"
    )
    why = c.test.partition("; inconclusive: ")[2]
    return dataclasses.replace(c, test=test + (f"; inconclusive: {why}" if why else ""))


@dataclass(frozen=True)
class Trend(_ToDict):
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
    p = _vector("params", params)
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
    _check("expect", expect, _TRENDS)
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
    test = f"t {_pct(confidence)} CI of the mean per-seed LS slope vs {xname}, n = {s.n} seeds"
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
        params=tuple(float(v) for v in p), n=s.n, mean_slope=s.mean, ci_low=s.ci_low,
        ci_high=s.ci_high, p_value=_wilcoxon(slopes),
        spearman=float(np.mean(rho)) if rho.size else math.nan, log_x=bool(log_x),
        expect=expect, verdict=word, test=test + "; Wilcoxon signed-rank p of the slopes reported",
    )  # fmt: skip


@dataclass(frozen=True)
class Rate(_ToDict):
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
    x = _vector("successes", successes)
    x = x[~np.isnan(x)]
    if not np.all((x == 0) | (x == 1)):
        raise ValueError(f"successes must be bools or 0/1 (None/NaN dropped), got {x.tolist()}")
    n, k = int(x.size), int(x.sum())
    lo = hi = math.nan
    if n > 0:
        ci = st.binomtest(k, n).proportion_ci(confidence_level=confidence, method="exact")
        lo, hi = float(ci.low), float(ci.high)
    word = "reproduced" if lo > threshold else "contradicted" if hi < threshold else "inconclusive"
    ci_name = f"exact Clopper-Pearson {_pct(confidence)} CI"
    test = f"{ci_name} of the rate over n = {n} seeds ({k} successes) vs threshold {threshold:g}"
    return Rate(n, k, k / n if n else math.nan, lo, hi, float(threshold), word, test)


def combine(verdicts: Iterable[str]) -> str:
    """The verdict of a claim made of several tests.

    ``"contradicted"`` if any is contradicted, ``"reproduced"`` if all are reproduced, else
    ``"inconclusive"``. The descriptive words of ``expect=None`` (``"less"``, ``"greater"``,
    ``"increasing"``, ``"decreasing"``) count as inconclusive: a test without a claimed
    direction cannot reproduce a claim.

    Raises:
        ValueError: if ``verdicts`` is empty or holds an unknown word.
    """
    words = list(verdicts)
    if not words:
        raise ValueError("combine needs at least one verdict, got none")
    for w in words:
        _check("each verdict", w, VERDICTS + _DESCRIPTIVE)
    if "contradicted" in words:
        return "contradicted"
    return "reproduced" if all(w == "reproduced" for w in words) else "inconclusive"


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


# ---------------------------------------------------------------- intervals within a range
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
    r = rate([v for v in _vector("values", values) if math.isfinite(v)], 0.5, confidence)
    return dataclasses.replace(s, ci_low=r.ci_low, ci_high=r.ci_high)


def _described(
    values: Iterable[float | None], confidence: float
) -> tuple[Summary, np.ndarray | None]:
    """:func:`describe` of ``values`` and their finite values, or ``None`` in their place
    where there is no spread to put an interval on (n < 2 or all equal)."""
    s = describe(values, confidence)
    if s.n < 2 or s.std == 0:
        return s, None
    x = _vector("values", values)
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
        low, high = _bootstrap(x, confidence)
        return dataclasses.replace(s, ci_low=low, ci_high=high)
    y = np.log(x)
    m, v, n = float(np.mean(y)), float(np.var(y, ddof=1)), x.size
    half = float(st.t.ppf(0.5 + confidence / 2, n - 1)) * math.sqrt(v / n + v**2 / (2 * (n - 1)))
    return dataclasses.replace(
        s, ci_low=math.exp(m + v / 2 - half), ci_high=math.exp(m + v / 2 + half)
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
    low, high = _bootstrap(x, confidence)
    return dataclasses.replace(s, ci_low=low, ci_high=high)
