"""Tests of pmoloc.analysis.stats: CI coverage on known distributions, hand-computed numbers,
verdicts."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import stats as st

from pmoloc.analysis.stats import (
    Comparison,
    Summary,
    describe,
    fmt_ci,
    paired,
    rate,
    trend,
    verdict,
)

REPS = 2000  # Monte-Carlo repetitions of the coverage tests
TOL = 3 * math.sqrt(0.95 * 0.05 / REPS)  # 3 binomial standard errors of a 95 % coverage


# --- coverage of known distributions ------------------------------------------------------


def test_describe_t_ci_covers_the_true_mean_95_percent():
    rng = np.random.default_rng(1)
    mu = 3.0
    covered = [describe(x) for x in rng.normal(mu, 2.0, size=(REPS, 10))]
    coverage = np.mean([s.ci_low <= mu <= s.ci_high for s in covered])
    # a normal (z) interval would give ~0.92 at n = 10 and fail this
    assert abs(coverage - 0.95) <= TOL, coverage


def test_paired_t_and_bootstrap_ci_cover_the_true_mean_difference():
    # n = 20: at n = 10 the percentile bootstrap's expected coverage is ~0.904 (it is roughly a
    # z interval with the ddof=0 std), too close to its 0.90 bound; at n = 20 it is ~0.929
    rng = np.random.default_rng(2)
    reps, delta = 1000, -1.0
    t_hits, boot_hits = 0, 0
    for _ in range(reps):
        base = rng.normal(10.0, 5.0, size=20)  # shared per-seed difficulty: strong correlation
        a = base + delta + rng.normal(0.0, 1.0, size=20)
        b = base + rng.normal(0.0, 1.0, size=20)
        c = paired(a, b)
        t_hits += c.ci_low <= delta <= c.ci_high
        boot_hits += c.boot_low <= delta <= c.boot_high
    # an unpaired interval would be inflated by the shared base and cover ~100 %
    assert abs(t_hits / reps - 0.95) <= 3 * math.sqrt(0.95 * 0.05 / reps), t_hits / reps
    assert 0.90 <= boot_hits / reps <= 0.97, boot_hits / reps


@pytest.mark.parametrize("p", [0.1, 0.3, 0.5, 0.8])
def test_clopper_pearson_covers_at_least_95_percent(p):
    n = 10
    by_k = {k: rate([True] * k + [False] * (n - k)) for k in range(n + 1)}
    # exact coverage: the probability of the k whose interval contains p (no Monte Carlo error)
    exact = sum(st.binom.pmf(k, n, p) for k, r in by_k.items() if r.ci_low <= p <= r.ci_high)
    assert exact >= 0.95, exact
    # and by simulation on seeded draws of n Bernoulli outcomes
    draws = np.random.default_rng(3).random((REPS, n)) < p
    hits = [rate(row).ci_low <= p <= rate(row).ci_high for row in draws[:50]]
    hits += [by_k[int(k)].ci_low <= p <= by_k[int(k)].ci_high for k in draws[50:].sum(axis=1)]
    assert np.mean(hits) >= 0.95 - TOL, np.mean(hits)


# --- describe ----------------------------------------------------------------------------


def test_describe_matches_hand_computed_numbers():
    s = describe([1.0, 2.0, 3.0, 4.0, 10.0])
    half = 2.7764451051977987 * math.sqrt(12.5) / math.sqrt(5)  # t_{0.975, 4} * std / sqrt(n)
    assert (s.n, s.mean) == (5, 4.0)
    assert s.std == pytest.approx(math.sqrt(12.5), rel=1e-12)  # squared deviations sum to 50
    assert (s.ci_low, s.ci_high) == pytest.approx((4.0 - half, 4.0 + half), rel=1e-12)
    lo, hi = st.t.interval(0.99, 4, loc=4.0, scale=math.sqrt(12.5 / 5))
    assert (describe([1, 2, 3, 4, 10], 0.99).ci_low, describe([1, 2, 3, 4, 10], 0.99).ci_high) == (
        pytest.approx(lo, rel=1e-12),
        pytest.approx(hi, rel=1e-12),
    )


def test_describe_drops_non_finite_and_handles_small_n():
    assert describe([1.0, math.nan, 2.0, None, math.inf, 3.0, -math.inf]) == describe([1, 2, 3])
    one = describe([5.0, math.nan])
    assert one.n == 1 and one.mean == 5.0
    assert math.isnan(one.std) and math.isnan(one.ci_low) and math.isnan(one.ci_high)
    empty = describe([])
    assert empty.n == 0 and math.isnan(empty.mean)
    const = describe([0.1] * 7)
    assert (const.mean, const.std, const.ci_low, const.ci_high) == (0.1, 0.0, 0.1, 0.1)


def test_describe_rejects_bad_input():
    with pytest.raises(ValueError, match="1-D"):
        describe([[1.0, 2.0], [3.0, 4.0]])
    with pytest.raises(ValueError, match="confidence"):
        describe([1.0, 2.0], confidence=95)


def test_to_dict_is_strict_json():
    d = describe([5.0]).to_dict()
    assert d == {"n": 1, "mean": 5.0, "std": None, "ci_low": None, "ci_high": None}
    assert all(type(v) in (int, float, type(None)) for v in d.values())
    json.dumps(paired([1.0], [2.0]).to_dict(), allow_nan=False)
    json.dumps(trend([1, 2], [[1.0, 2.0], [2.0, 3.0]], None).to_dict(), allow_nan=False)
    json.dumps(rate([]).to_dict(), allow_nan=False)


# --- verdict -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("lo", "hi", "expect", "word"),
    [
        (-2.0, -1.0, "less", "reproduced"),
        (-2.0, -1.0, "greater", "contradicted"),
        (1.0, 2.0, "greater", "reproduced"),
        (1.0, 2.0, "less", "contradicted"),
        (-1.0, 1.0, "less", "inconclusive"),
        (-1.0, 0.0, "less", "inconclusive"),  # touching 0: strict exclusion
        (0.0, 1.0, "greater", "inconclusive"),
        (0.0, 1.0, "less", "inconclusive"),
        (0.0, 0.0, "less", "inconclusive"),
        (math.nan, math.nan, "greater", "inconclusive"),
        (-2.0, -1.0, None, "less"),
        (1.0, 2.0, None, "greater"),
        (-1.0, 1.0, None, "inconclusive"),
        (0.0, 1.0, None, "inconclusive"),
    ],
)
def test_verdict_table(lo, hi, expect, word):
    assert verdict(lo, hi, expect) == word


def test_verdict_rejects_unknown_expect():
    with pytest.raises(ValueError, match="expect"):
        verdict(-1.0, 1.0, "lower")


# --- paired -------------------------------------------------------------------------------


def _seeds(seed: int = 0, n: int = 10) -> tuple[np.random.Generator, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng, rng.normal(10.0, 3.0, size=n)  # per-seed baseline error of a method


def test_paired_clear_improvement_is_reproduced_and_the_opposite_contradicted():
    rng, b = _seeds()
    a = b - 1.0 + rng.normal(0.0, 0.2, size=b.size)
    better = paired(a, b, expect="less")
    assert better.verdict == "reproduced" and better.ci_high < 0
    assert (better.n, better.wins, better.losses) == (10, 10, 0)
    assert better.mean_diff == pytest.approx(np.mean(a - b), rel=1e-12)
    assert better.p_value == pytest.approx(st.wilcoxon(a - b).pvalue) and better.p_value < 0.01
    assert better.boot_low < better.mean_diff < better.boot_high < 0
    assert "paired t 95 % CI of mean(a − b) over n = 10 seeds" in better.test
    assert paired(b, a, expect="less").verdict == "contradicted"
    assert paired(a, b).verdict == "less" and paired(b, a).verdict == "greater"


def test_paired_noise_around_zero_is_inconclusive():
    rng, b = _seeds(1)
    e = rng.normal(0.0, 1.0, size=b.size)
    c = paired(b + e - e.mean(), b, expect="less")  # differences of mean exactly ~0
    assert c.ci_low < 0 < c.ci_high and c.verdict == "inconclusive"
    assert paired(b + e - e.mean(), b).verdict == "inconclusive"


def test_paired_identical_sides_collapse_to_zero():
    _, b = _seeds(2)
    c = paired(b, b.copy(), expect="less")
    assert (c.ci_low, c.ci_high, c.boot_low, c.boot_high) == (0.0, 0.0, 0.0, 0.0)
    assert (c.mean_diff, c.std_diff, c.p_value, c.wins, c.losses) == (0.0, 0.0, 1.0, 0, 0)
    assert c.verdict == "inconclusive"


def test_paired_drops_non_finite_pairs_and_small_n():
    c = paired([1.0, math.nan, 3.0, 4.0, None], [0.5, 2.0, math.inf, 3.0, 1.0])
    assert c.n == 2 and c.mean_diff == pytest.approx(0.75)
    one = paired([1.0, math.nan], [0.0, 1.0], expect="greater")
    assert one.n == 1 and one.mean_diff == 1.0 and one.verdict == "inconclusive"
    assert all(math.isnan(v) for v in (one.ci_low, one.ci_high, one.boot_low, one.p_value))


def test_paired_is_deterministic():
    rng, b = _seeds(3)
    a = b + rng.normal(0.0, 1.0, size=b.size)
    assert paired(a, b).to_dict() == paired(a, b).to_dict()


def test_paired_rejects_bad_input():
    with pytest.raises(ValueError, match="equal length"):
        paired([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="expect"):
        paired([1.0, 2.0], [1.0, 2.0], expect="smaller")
    with pytest.raises(ValueError, match="1-D"):
        paired([[1.0, 2.0]], [[1.0, 2.0]])


# --- trend -------------------------------------------------------------------------------

P = np.array([1.0, 2.0, 3.0, 4.0, 5.0])


def _noisy(shape: np.ndarray, sd: float = 0.3, seeds: int = 10, seed: int = 5) -> np.ndarray:
    """``shape[p] + noise``: a (P, S) array, one column per seed with its own offset."""
    rng = np.random.default_rng(seed)
    offset = rng.normal(0.0, 2.0, size=seeds)
    return shape[:, None] + offset[None, :] + rng.normal(0.0, sd, size=(shape.size, seeds))


def test_trend_increasing_with_noise():
    y = _noisy(0.5 * P)
    up = trend(P, y, expect="increasing")
    assert up.verdict == "reproduced" and up.n == 10 and up.ci_low > 0
    assert up.mean_slope == pytest.approx(0.5, abs=0.1)
    slopes = [st.linregress(P, y[:, s]).slope for s in range(10)]
    assert up.mean_slope == pytest.approx(np.mean(slopes), rel=1e-10)
    assert up.p_value == pytest.approx(st.wilcoxon(slopes).pvalue)
    rho = np.mean([st.spearmanr(P, y[:, s]).statistic for s in range(10)])
    assert up.spearman == pytest.approx(rho, rel=1e-10) and up.spearman > 0.7
    assert trend(P, y, expect="decreasing").verdict == "contradicted"
    assert trend(P, y, None).verdict == "increasing"
    assert trend(P, -y, None).verdict == "decreasing"
    assert trend(P, -y, "decreasing").verdict == "reproduced"
    assert up.params == tuple(P) and not up.log_x and "n = 10 seeds" in up.test


def test_trend_flat_is_inconclusive():
    y = _noisy(np.zeros_like(P), sd=1.0, seed=6)
    for expect in ("increasing", "decreasing", None):
        assert trend(P, y, expect).verdict == "inconclusive"


def test_trend_u_shape_is_not_reproduced():
    symmetric = trend([1, 2, 3], _noisy(np.array([1.0, 0.0, 1.0]), sd=0.05), "increasing")
    assert symmetric.verdict == "inconclusive"
    # lopsided U: only the last step rises, a little more than the first falls, so the mean
    # LS slope is significantly > 0 ...
    lopsided = trend([1, 2, 3, 4], _noisy(np.array([1.0, 0.0, 0.0, 1.5]), sd=0.05), "increasing")
    assert lopsided.ci_low > 0
    # ... but the significant fall 1 -> 2 makes it no monotone increase
    assert lopsided.verdict == "inconclusive"
    assert "not monotone: step 1 -> 2" in lopsided.test
    # a monotone shape with one flat stretch passes the same guard
    step = trend([1, 2, 3, 4], _noisy(np.array([0.0, 0.0, 0.0, 1.0]), sd=0.05), "increasing")
    assert step.verdict == "reproduced"


def test_trend_log_x():
    sigma = np.array([0.01, 0.1, 1.0, 10.0])
    y = _noisy(-2.0 * np.log10(sigma), sd=0.1, seed=7)
    per_decade = trend(sigma, y, "decreasing", log_x=True)
    assert per_decade.verdict == "reproduced" and per_decade.log_x
    assert per_decade.mean_slope == pytest.approx(-2.0, abs=0.1)
    assert "log10(param)" in per_decade.test
    linear = trend(sigma, y, "decreasing")
    assert linear.mean_slope == pytest.approx(np.mean(np.polyfit(sigma, y, 1)[0]), rel=1e-10)
    assert linear.mean_slope > -1.0  # per unit of sigma, not per decade
    with pytest.raises(ValueError, match="log_x"):
        trend([0.0, 1.0], [[1.0], [2.0]], None, log_x=True)


def test_trend_drops_seeds_with_any_non_finite_value():
    y = _noisy(0.5 * P)
    y[2, 3], y[0, 5], y[4, 5] = math.nan, math.inf, math.nan
    kept = [s for s in range(10) if s not in (3, 5)]
    dropped = trend(P, y, "increasing")
    assert dropped.n == 8
    assert dropped.to_dict() == trend(P, y[:, kept], "increasing").to_dict()


def test_trend_rejects_bad_input():
    y = _noisy(P)
    with pytest.raises(ValueError, match=r"shape \(P, S\) = \(5, S\), got \(4, 10\)"):
        trend(P, y[:4], "increasing")
    with pytest.raises(ValueError, match="shape"):
        trend(P, y[:, 0], "increasing")
    with pytest.raises(ValueError, match="params"):
        trend([1.0], [[1.0, 2.0]], "increasing")
    with pytest.raises(ValueError, match="params"):
        trend(P[::-1], y, "increasing")
    with pytest.raises(ValueError, match="expect"):
        trend(P, y, "greater")


# --- rate / fmt_ci --------------------------------------------------------------------


def test_rate_verdicts():
    all_ok = rate([True] * 10)
    assert (all_ok.n, all_ok.k, all_ok.rate, all_ok.verdict) == (10, 10, 1.0, "reproduced")
    assert all_ok.ci_low == pytest.approx(0.025**0.1, rel=1e-9) and all_ok.ci_high == 1.0
    none_ok = rate([0] * 10)
    assert none_ok.verdict == "contradicted"
    assert none_ok.ci_high == pytest.approx(1 - 0.025**0.1, rel=1e-9)
    half = rate([1, 0] * 5)
    assert half.verdict == "inconclusive" and "n = 10" in half.test
    assert rate([1] * 9 + [0], threshold=0.9).verdict == "inconclusive"
    assert rate([True, None, math.nan, False]).n == 2
    assert rate([]).verdict == "inconclusive"


def test_rate_rejects_bad_input():
    with pytest.raises(ValueError, match="0/1"):
        rate([1, 0, 2])
    with pytest.raises(ValueError, match="threshold"):
        rate([1, 0], threshold=1.5)


def test_fmt_ci():
    assert fmt_ci(Summary(10, 2.04, 0.31, 1.80, 2.28)) == "2.04 ± 0.31 [1.80, 2.28], n = 10"
    assert fmt_ci(describe([5.0])) == "5.00 ± – [–, –], n = 1"
    c = paired([1.0, 2.0, 3.0], [0.0, 0.0, 0.0])
    assert isinstance(c, Comparison)
    assert fmt_ci(c, digits=1) == f"2.0 ± 1.0 [{c.ci_low:.1f}, {c.ci_high:.1f}], n = 3"
    assert fmt_ci(rate([1] * 10)) == "1.00 [0.69, 1.00], n = 10"
    with pytest.raises(TypeError):
        fmt_ci(1.0)


# --- degenerate data decide nothing --------------------------------------------------------


def test_zero_or_rounding_level_spread_or_n_below_3_is_inconclusive():
    # zero spread made a t interval of width 0: "certainly above the bound"
    assert paired([3, 3], [2, 2], "less").verdict == "inconclusive"
    assert paired([3.0, 3.0, 3.0], [2.0, 2.0, 2.0], "less").verdict == "inconclusive"
    assert "n = 2 < 3" in paired([3, 3], [2, 2], "less").test
    # differences at the last bit of values ~1 are rounding, not an effect
    ulps = np.array([4, 4, 5, 4, 4, 5, 4, 4])
    tiny = paired(1.0 + ulps * 2**-52, np.ones(8), "greater")
    assert tiny.ci_low > 0 and tiny.verdict == "inconclusive", tiny
    assert "rounding level" in tiny.test
    assert paired([5.5e-17, 5.5e-17], [0.0, 0.0], "greater").verdict == "inconclusive"
    # the same spread relative to values of its own size is a real (if small) effect
    real = paired([1.0e-15, 1.1e-15, 1.2e-15], [0.0, 0.0, 0.0], "greater")
    assert real.verdict == "reproduced", real
    # a trend whose seeds all have exactly the same slope
    y = np.array([[1.0, 2.0, 3.0], [2.0, 3.0, 4.0], [3.0, 4.0, 5.0]])
    flat_spread = trend([1.0, 2.0, 3.0], y, "increasing")
    assert flat_spread.verdict == "inconclusive" and "rounding level" in flat_spread.test
