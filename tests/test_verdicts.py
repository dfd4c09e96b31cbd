"""Tests of pmoloc.analysis.verdicts: error rates under simulated nulls, each verdict word, power,
sign-flip, BCa and censored-time tests against independent computations."""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from fractions import Fraction

import numpy as np
import pytest
from scipy import stats as st

from pmoloc.analysis import stats
from pmoloc.analysis.stats import BOOT_SEED
from pmoloc.analysis.verdicts import (
    N_FLIPS,
    WORDS,
    bca_ci,
    censored,
    decide,
    decide_all,
    holm,
    km_median,
    logrank,
    logrank_evidence,
    rate_evidence,
    restricted_mean,
    seeds_needed,
    signflip_evidence,
    signflip_p,
    signflip_power,
    t_evidence,
    t_power,
    verdict_words,
)

REPS = 4000  #: simulated families of the null-rate tests
ALPHA = 0.05
#: a rate at most α, with 3 binomial standard errors of simulation error at REPS
BOUND = ALPHA + 3 * math.sqrt(ALPHA * (1 - ALPHA) / REPS)
M, N = 21, 10  #: conditions of a study, seeds per condition
SESOI = 0.5  #: in units of the per-seed spread of the simulated differences


# ---------------------------------------------------------------- Holm
def _holm_by_definition(p: list[float]) -> list[float]:
    """Holm's step-down rule written out: the smallest α at which each test is rejected."""
    m, order = len(p), sorted(range(len(p)), key=lambda i: p[i])
    out, running = [0.0] * m, 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out


def test_holm_matches_the_textbook_and_the_definition():
    # sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1 -> 0.02, 0.03, 0.06, 0.04 -> max so far
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02], abs=1e-15)
    rng = np.random.default_rng(5)
    for _ in range(50):
        p = rng.random(int(rng.integers(1, 25))) ** 3
        assert holm(p) == pytest.approx(_holm_by_definition(list(p)), abs=1e-15)
    rows = rng.random((7, 5))
    assert np.array_equal(holm(rows), np.stack([holm(r) for r in rows]))
    with_nan = holm([0.01, math.nan, 0.02])  # NaN counts in m (as p = 1) and stays NaN
    assert with_nan[0] == pytest.approx(0.03) and math.isnan(with_nan[1])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        holm([0.5, 1.5])


# ---------------------------------------------------------------- the null rates
def _t_family(d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """p, TOST p and estimate of t tests along the last axis (scipy's own t tests)."""
    p = st.ttest_1samp(d, 0.0, axis=-1).pvalue
    low = st.ttest_1samp(d, -SESOI, axis=-1, alternative="greater").pvalue
    high = st.ttest_1samp(d, SESOI, axis=-1, alternative="less").pvalue
    return p, np.maximum(low, high), d.mean(axis=-1)


def _signflip_family(d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact sign-flip p, TOST p and estimate along the last axis, by enumeration."""
    n = d.shape[-1]
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=n)))  # (2**n, n)
    tol = 16 * np.finfo(float).eps * np.abs(d).sum(axis=-1, keepdims=True)

    def p_of(x: np.ndarray, side: str) -> np.ndarray:
        sums, obs = x @ signs.T, x.sum(axis=-1, keepdims=True)
        if side == "two":
            return np.mean(np.abs(sums) >= np.abs(obs) - tol, axis=-1)
        if side == "greater":
            return np.mean(sums >= obs - tol, axis=-1)
        return np.mean(sums <= obs + tol, axis=-1)

    p_eq = np.maximum(p_of(d + SESOI, "greater"), p_of(d - SESOI, "less"))
    return p_of(d, "two"), p_eq, d.mean(axis=-1)


def _null_differences(kind: str, reps: int, rng: np.random.Generator) -> np.ndarray:
    """``(reps, M, N)`` paired differences of two arms with the same distribution."""
    if kind == "normal":
        return rng.normal(10.0, 3.0, (reps, M, N)) - rng.normal(10.0, 3.0, (reps, M, N))
    # lognormal arms with CV 0.85, like overshoot: each arm skewed, their difference symmetric
    sigma = math.sqrt(math.log(1 + 0.85**2))
    return rng.lognormal(0.0, sigma, (reps, M, N)) - rng.lognormal(0.0, sigma, (reps, M, N))


def _words(p, p_eq, est, holm_inside: bool) -> np.ndarray:
    expect = ["less"] * p.shape[-1]
    if holm_inside:
        return verdict_words(p, p_eq, est, expect)[0]
    # the broken rule: each condition judged alone at α, "reproduced" if any holds
    cols = [(p[:, j : j + 1], p_eq[:, j : j + 1], est[:, j : j + 1]) for j in range(M)]
    each = np.stack([verdict_words(*c, expect[:1])[0] for c in cols], axis=-1)
    has_for, has_against = (each == "reproduced").any(-1), (each == "contradicted").any(-1)
    return np.where(
        has_for & has_against,
        "mixed",
        np.where(has_for, "reproduced", np.where(has_against, "contradicted", "inconclusive")),
    )


@functools.cache
def _null_study_tests(data: str, decider: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The study families' p-values, equivalence p-values and estimates under the global
    null, once per data and decider: the Holm rule and the broken rule judge the same draws.
    The arrays are read-only: no test can change another's data."""
    rng = np.random.default_rng({"normal": 11, "lognormal": 12}[data])
    reps = REPS if decider == "t" else REPS // 4  # 2**10 sign patterns per test
    d = _null_differences(data, reps, rng)
    family = _t_family if decider == "t" else _signflip_family
    parts = [family(chunk) for chunk in np.array_split(d, max(1, reps // 250))]
    out = tuple(np.concatenate(x) for x in zip(*parts, strict=True))
    for a in out:
        a.flags.writeable = False
    return out  # type: ignore[return-value]


@pytest.mark.parametrize("holm_inside", [True, False], ids=["holm", "broken-no-holm"])
@pytest.mark.parametrize(
    ("data", "decider"),
    [("normal", "t"), ("lognormal", "t"), ("lognormal", "signflip")],
)
def test_study_rule_reproduces_at_most_5_percent_under_the_global_null(data, decider, holm_inside):
    p, p_eq, est = _null_study_tests(data, decider)
    reps = len(p)
    words = _words(p, p_eq, est, holm_inside)
    bound = ALPHA + 3 * math.sqrt(ALPHA * (1 - ALPHA) / reps)
    reproduced = float(np.mean(words == "reproduced"))
    some_effect = float(np.mean(np.isin(words, ["reproduced", "contradicted", "mixed"])))
    if holm_inside:
        assert reproduced <= bound, reproduced
        assert some_effect <= bound, some_effect  # Holm's family-wise error rate
    else:  # "any of 21 conditions" without Holm: ~1 - 0.975**21 = 41 %
        assert reproduced > bound, reproduced


def _figure_family(rng: np.random.Generator) -> list:
    """A figure's three primary tests under the null, built by the real builders."""
    sigma = math.sqrt(math.log(1 + 0.85**2))
    normal = rng.normal(10.0, 3.0, N) - rng.normal(10.0, 3.0, N)
    skewed = rng.lognormal(0.0, sigma, N) - rng.lognormal(0.0, sigma, N)
    return [
        t_evidence("error", normal, "less", SESOI * 3 * math.sqrt(2)),
        t_evidence("overshoot", skewed, "less", SESOI),
        rate_evidence("converged", rng.random(N) < 0.5, 0.5, "greater", 0.2),
    ]


@functools.cache
def _figure_families() -> tuple[tuple, ...]:
    rng = np.random.default_rng(13)
    return tuple(tuple(_figure_family(rng)) for _ in range(REPS))


@pytest.mark.parametrize("holm_inside", [True, False], ids=["holm", "broken-no-holm"])
def test_figure_rule_reproduces_at_most_5_percent_under_the_global_null(holm_inside):
    families = _figure_families()
    if holm_inside:  # the real path: decide() on the builders' Evidence
        words = np.array([decide(f).verdict for f in families])
    else:  # the broken rule: each test judged alone at α
        each = np.stack(
            [
                verdict_words(
                    *(
                        np.array([[getattr(f[j], k)] for f in families])
                        for k in ("p_value", "p_equivalence", "estimate")
                    ),
                    [families[0][j].expect],
                )[0]
                for j in range(3)
            ],
            axis=-1,
        )
        has_for, has_against = (each == "reproduced").any(-1), (each == "contradicted").any(-1)
        one = np.where(has_against, "contradicted", "inconclusive")
        words = np.where(has_for & has_against, "mixed", np.where(has_for, "reproduced", one))
    reproduced = float(np.mean(words == "reproduced"))
    some_effect = float(np.mean(np.isin(words, ["reproduced", "contradicted", "mixed"])))
    if holm_inside:
        assert reproduced <= BOUND and some_effect <= BOUND, (reproduced, some_effect)
    else:
        assert some_effect > BOUND, some_effect


# ---------------------------------------------------------------- each verdict word
def _noise(seed: int, mean: float, sd: float, n: int = N) -> np.ndarray:
    return np.random.default_rng(seed).normal(mean, sd, n)


def test_reproduced_contradicted_and_inconclusive():
    better = t_evidence("a − b", _noise(1, -2.0, 1.0), "less", SESOI)
    worse = t_evidence("a − b", _noise(2, 2.0, 1.0), "less", SESOI)
    noisy = t_evidence("a − b", _noise(3, 0.0, 1.0), "less", 0.1)
    assert decide([better]).verdict == "reproduced"
    assert decide([worse]).verdict == "contradicted"
    assert decide([noisy]).verdict == "inconclusive"
    assert decide([better, noisy]).roles == ("for", "open")
    assert decide([better, noisy]).verdict == "reproduced"
    assert set(WORDS) == {"reproduced", "contradicted", "mixed", "equivalent", "inconclusive"}


def _per_test_rule(evidence):
    """A rule without Holm or TOST: each test's CI alone, contradicted wins, all-reproduced
    needed."""
    words = [stats.verdict(e.ci_low, e.ci_high, e.expect) for e in evidence]
    if "contradicted" in words:
        return "contradicted"
    return "reproduced" if all(w == "reproduced" for w in words) else "inconclusive"


@pytest.mark.parametrize("rule", ["decide", "broken-per-test-ci"])
def test_mixed_when_surviving_results_point_both_ways(rule):
    fam = [
        t_evidence("short horizon", _noise(4, -2.0, 1.0), "less", SESOI),
        t_evidence("long horizon", _noise(5, 2.0, 1.0), "less", SESOI),
        t_evidence("middle", _noise(6, 0.0, 1.0), "less", SESOI),
    ]
    word = decide(fam).verdict if rule == "decide" else _per_test_rule(fam)
    assert (word == "mixed") == (rule == "decide"), word


def _no_tost(evidence):
    return [dataclasses.replace(e, p_equivalence=math.nan) for e in evidence]


@pytest.mark.parametrize("tost", [True, False], ids=["tost", "broken-no-tost"])
def test_equivalent_when_every_effect_is_shown_within_the_sesoi(tost):
    rng = np.random.default_rng(7)
    words = []
    for _ in range(200):  # three arms identical up to small noise (fig9d-like)
        fam = [t_evidence(f"arm {i}", rng.normal(0.0, 0.2, N), "less", SESOI) for i in range(3)]
        words.append(decide(fam if tost else _no_tost(fam)).verdict)
    rate = words.count("equivalent") / len(words)
    if tost:  # each TOST's power here is > 0.99
        assert rate > 0.9, rate
    else:
        assert rate == 0.0, rate


@pytest.mark.parametrize("tost", [True, False], ids=["tost", "broken-no-tost"])
def test_significant_but_smaller_than_the_sesoi_is_not_reproduced(tost):
    # a real effect of 0.1 (CI far from 0) against a SESOI of 0.5 (fig9b's M step-like)
    e = t_evidence("M 120 -> 1200", _noise(8, -0.1, 0.05, 30), "less", SESOI)
    assert e.p_value < 1e-10 and e.ci_high < 0
    d = decide([e] if tost else _no_tost([e]))
    if tost:
        assert (d.verdict, d.roles) == ("equivalent", ("negligible",))
    else:
        assert d.verdict == "reproduced"


def test_equivalent_is_rare_when_the_true_effect_is_at_the_sesoi():
    # the boundary of the equivalence null: P(equivalent) <= α by the TOST
    rng = np.random.default_rng(9)
    d = rng.normal(SESOI, 0.3, (REPS, 3, 25))
    p, p_eq, est = _t_family(d)
    words = verdict_words(p, p_eq, est, ["greater"] * 3)[0]
    assert np.mean(words == "equivalent") <= BOUND


@pytest.mark.parametrize("holm_level", [True, False], ids=["alpha-over-m", "broken-alpha"])
def test_underpowered_flag(holm_level):
    tiny = signflip_evidence("overshoot", _noise(10, 1.0, 1.0, 5), "greater", SESOI)
    assert decide([tiny]).underpowered  # n = 5: no sign pattern reaches p < 0.05
    n_ok = seeds_needed(SESOI, 1.0, alpha=ALPHA / M)
    fam = [
        dataclasses.replace(
            t_evidence(f"c{i}", _noise(20 + i, 0.0, 1.0, n_ok), "less", SESOI, pilot_sd=1.0)
        )
        for i in range(M)
    ]
    assert not decide(fam).underpowered
    n_alone = seeds_needed(SESOI, 1.0)  # enough for one test at α, not for 21 under Holm
    fam = [
        t_evidence(f"c{i}", _noise(50 + i, 0.0, 1.0, n_alone), "less", SESOI, pilot_sd=1.0)
        for i in range(M)
    ]
    flag = decide(fam).underpowered if holm_level else decide(fam, alpha=ALPHA * M).underpowered
    assert flag == holm_level


def test_degenerate_data_decide_nothing():
    for d in ([1.0, 1.0], [5.5e-17, 5.5e-17], [3.0] * 10, [1.0 + 2**-52, 1.0, 1.0 + 2**-51]):
        for build in (t_evidence, signflip_evidence):
            e = build("x", d, "greater", SESOI, magnitude=1.0 if d[0] > 0.5 else None)
            assert math.isnan(e.p_value) and "decides nothing" in e.test, (d, e)
            assert decide([e]).verdict == "inconclusive"


# ---------------------------------------------------------------- the builders
def test_t_evidence_matches_scipy():
    d = _noise(30, 0.3, 1.0)
    e = t_evidence("d", d, "greater", SESOI)
    assert e.p_value == pytest.approx(st.ttest_1samp(d, 0.0).pvalue, rel=1e-12)
    lo, hi = st.t.interval(0.95, N - 1, loc=d.mean(), scale=st.sem(d))
    assert (e.ci_low, e.ci_high) == pytest.approx((lo, hi), rel=1e-12)
    upper = st.ttest_1samp(d, SESOI, alternative="less").pvalue
    lower = st.ttest_1samp(d, -SESOI, alternative="greater").pvalue
    assert e.p_equivalence == pytest.approx(max(upper, lower), rel=1e-12)
    assert e.median == np.median(d)
    # the TOST at α is the (1 − 2α) CI inside ±SESOI
    lo90, hi90 = st.t.interval(0.90, N - 1, loc=d.mean(), scale=st.sem(d))
    assert (e.p_equivalence < ALPHA) == (-SESOI < lo90 and hi90 < SESOI)


def test_trend_slopes_feed_the_t_evidence():
    params = [0.01, 0.1, 1.0]
    rng = np.random.default_rng(31)
    y = 2.0 * np.log10(params)[:, None] + rng.normal(0.0, 0.5, (3, N))
    slopes, magnitude = stats.seed_slopes(params, y, log_x=True)
    tr = stats.trend(params, y, "increasing", log_x=True)
    e = t_evidence("slope", slopes, "greater", SESOI, magnitude=magnitude)
    assert (e.ci_low, e.ci_high) == pytest.approx((tr.ci_low, tr.ci_high), rel=1e-12)
    assert decide([e]).verdict == "reproduced"


def test_rate_evidence_matches_binomial_tests():
    e = rate_evidence("converged", [1] * 9 + [0], 0.5, "greater", 0.2)
    assert e.p_value == pytest.approx(st.binomtest(9, 10, 0.5).pvalue, rel=1e-12)
    assert e.estimate == pytest.approx(0.4)
    assert decide([e]).verdict == "reproduced"
    assert decide([rate_evidence("c", [0] * 10, 0.5, "greater", 0.2)]).verdict == "contradicted"


# ---------------------------------------------------------------- power
def test_t_power_matches_the_textbook_and_simulation():
    # the classic one-sample design: d = 0.5, two-sided α = 0.05 needs n = 34 (power 0.808)
    assert t_power(0.5, 1.0, 34) == pytest.approx(0.8078, abs=5e-5)
    assert t_power(0.5, 1.0, 33) < 0.8 <= t_power(0.5, 1.0, 34)
    assert seeds_needed(0.5, 1.0, minimum=2) == 34
    assert seeds_needed(2.0, 1.0) == 10  # never fewer than 10
    rng = np.random.default_rng(32)
    reps = 20_000
    x = rng.normal(0.8, 1.0, (reps, N))
    se = 3 * math.sqrt(0.25 / reps)
    two = np.mean(st.ttest_1samp(x, 0.0, axis=1).pvalue < ALPHA)
    assert abs(two - t_power(0.8, 1.0, N)) < se
    one = np.mean(st.ttest_1samp(x, 0.0, axis=1, alternative="greater").pvalue < ALPHA)
    assert abs(one - t_power(0.8, 1.0, N, alternative="greater")) < se
    assert abs(t_power(0.0, 1.0, N) - ALPHA) < 1e-12  # size at the null


def test_signflip_and_wilcoxon_power():
    assert signflip_power(5.0, 1.0, 5) == 0.0  # smallest two-sided p at n = 5 is 0.0625
    assert signflip_power(5.0, 1.0, 6) > 0.9  # 2 / 64 < 0.05
    assert signflip_power(0.5, 1.0, 34) == pytest.approx(t_power(0.5, 1.0, 34), rel=1e-12)
    assert seeds_needed(0.5, 1.0, test="wilcoxon", minimum=2) == 35  # 34 / (3 / π) -> 35.6
    assert seeds_needed(0.5, 1.0, test="signflip", minimum=2) == 34
    # the asymptotic-efficiency approximations against simulated exact tests
    rng = np.random.default_rng(33)
    reps = 1000
    se = 3 * math.sqrt(0.25 / reps)
    x = rng.normal(0.6, 1.0, (reps, 20))
    wil = np.mean([st.wilcoxon(r).pvalue < ALPHA for r in x])
    assert abs(wil - signflip_power(0.6, 1.0, 20, efficiency=3 / math.pi)) < se
    x = rng.normal(0.8, 1.0, (reps, N))
    flip = np.mean(_signflip_family(x)[0] < ALPHA)
    assert abs(flip - signflip_power(0.8, 1.0, N)) < se


def test_t_power_against_scipy_nct():
    for effect, n, alpha in ((0.5, 10, 0.05), (1.2, 7, 0.01), (-0.3, 40, 0.05 / 21)):
        c = st.t.ppf(1 - alpha / 2, n - 1)
        nc = effect * math.sqrt(n)
        want = st.nct.sf(c, n - 1, nc) + st.nct.cdf(-c, n - 1, nc)
        assert t_power(effect, 1.0, n, alpha) == pytest.approx(want, rel=1e-10)


# ---------------------------------------------------------------- sign-flip and BCa
def _enumerated_p(d: list[int]) -> Fraction:
    obs = abs(sum(d))
    hits = sum(
        abs(sum(s * x for s, x in zip(signs, d, strict=True))) >= obs
        for signs in itertools.product((-1, 1), repeat=len(d))
    )
    return Fraction(hits, 2 ** len(d))


def test_signflip_exact_p_equals_enumeration():
    rng = np.random.default_rng(40)
    for n in (3, 6, 10):
        d = [int(v) for v in rng.integers(-5, 9, n)]
        assert signflip_p(d) == float(_enumerated_p(d))
    assert signflip_p([1.0] * 5) == 2 / 32


def test_signflip_monte_carlo_beyond_16_is_within_simulation_error():
    d = [int(v) for v in np.random.default_rng(41).integers(-3, 6, 18)]
    signs = np.array(list(itertools.product((-1, 1), repeat=18)), dtype=np.int64)
    exact = float(np.mean(np.abs(signs @ np.array(d)) >= abs(sum(d))))
    p = signflip_p(d)
    assert abs(p - exact) < 3 * math.sqrt(exact * (1 - exact) / N_FLIPS) + 1 / N_FLIPS


def test_bca_ci_is_the_bca_interval():
    x = np.random.default_rng(42).lognormal(0.0, 1.5, 12)  # skewed: BCa != percentile
    lo, hi = bca_ci(x)
    res = st.bootstrap((x,), np.mean, method="BCa", rng=np.random.default_rng(BOOT_SEED))
    boot = res.bootstrap_distribution
    # BCa written out: bias correction z0 and jackknife acceleration a (Efron 1987)
    z0 = st.norm.ppf(np.mean(boot < x.mean()))
    jack = np.array([np.delete(x, i).mean() for i in range(x.size)])
    u = jack.mean() - jack
    a = np.sum(u**3) / (6 * np.sum(u**2) ** 1.5)
    z = st.norm.ppf([0.025, 0.975])
    levels = st.norm.cdf(z0 + (z0 + z) / (1 - a * (z0 + z)))
    # the two may differ only by interpolation between neighbouring order statistics
    ranked = np.sort(boot)
    for got, level in ((lo, levels[0]), (hi, levels[1])):
        k = int(level * (boot.size - 1))
        assert ranked[k - 1] <= got <= ranked[k + 2], (got, ranked[k - 1 : k + 3])
    percentile = np.percentile(boot, [2.5, 97.5])
    k = int(0.975 * (boot.size - 1))
    assert hi - percentile[1] > 10 * (ranked[k + 1] - ranked[k])  # the skew moves the interval
    assert all(math.isnan(v) for v in bca_ci([1.0, 1.0, 1.0]))


# ---------------------------------------------------------------- censored times
#: Freireich et al. (1963) remission times (weeks), 6-MP and placebo: the textbook
#: Kaplan–Meier / log-rank example (Kleinbaum & Klein, Survival Analysis, ch. 2).
MP_DONE = [6, 6, 6, 7, 10, 13, 16, 22, 23]
MP_CENSORED = [6, 9, 10, 11, 17, 19, 20, 25, 32, 32, 34, 35]
PLACEBO = [1, 1, 2, 2, 3, 4, 4, 5, 5, 8, 8, 8, 8, 11, 11, 12, 12, 15, 17, 22, 23]


def test_km_median_and_logrank_on_the_freireich_data():
    mp = st.CensoredData(uncensored=MP_DONE, right=MP_CENSORED)
    placebo = st.CensoredData(uncensored=PLACEBO)
    a, b = km_median(mp), km_median(placebo)
    assert (a.median, a.n, a.events) == (23.0, 21, 9)
    assert (b.median, b.n, b.events) == (8.0, 21, 21)
    assert a.ci_low <= a.median <= a.ci_high and b.ci_low <= b.median <= b.ci_high
    r = logrank(mp, placebo)
    assert r.statistic**2 == pytest.approx(16.79, abs=0.005)  # chi-square 16.79, 1 df
    assert r.statistic < 0 and r.p_value == pytest.approx(4.17e-5, abs=5e-7)


def test_censored_iterations_are_never_run_length_plus_one():
    data = censored([0, None, 3, None], [10, 10, 10, 8])
    assert len(data) == 4 and data.num_censored() == 2
    sf = st.ecdf(data).sf  # events at 1 and 4 (the survival drops), censored at 8 and 10
    assert sf.quantiles.tolist() == [1.0, 4.0, 8.0, 10.0]
    # S(t): a product of ratios 3/4, 2/3 (or its exp-log form): a few roundings
    assert sf.probabilities == pytest.approx([0.75, 0.5, 0.5, 0.5], rel=8 * np.finfo(float).eps)
    assert km_median(data).median == 4.0  # S(1) = 3/4, S(4) = 3/4 * 2/3 = 1/2
    rarely = censored([0, None, None, None], [10, 10, 10, 8])
    assert km_median(rarely).median == math.inf  # S stays at 3/4: the median is not reached
    with pytest.raises(ValueError, match="differ in length"):
        censored([0], [10, 10])


def test_rate_evidence_agrees_with_scipy_for_every_outcome():
    for n, threshold in ((10, 0.5), (13, 0.3)):
        for k in range(n + 1):
            e = rate_evidence("r", [1] * k + [0] * (n - k), threshold, "greater", 0.2)
            ref = st.binomtest(k, n, threshold)
            ci = ref.proportion_ci(0.95, method="exact")
            assert e.p_value == pytest.approx(ref.pvalue, rel=1e-9)
            assert (e.ci_low + threshold, e.ci_high + threshold) == pytest.approx(
                (ci.low, ci.high), abs=1e-12
            )
            lo = st.binomtest(k, n, threshold - 0.2, alternative="greater").pvalue
            hi = st.binomtest(k, n, threshold + 0.2, alternative="less").pvalue
            assert e.p_equivalence == pytest.approx(max(lo, hi), rel=1e-9)


# ---------------------------------------------------------------- conjunctions
@functools.cache
def _conjunction_families(second_mean: float, reps: int = REPS) -> tuple[tuple, ...]:
    """Two parts "value − bound < 0": the first holds clearly (true mean −3 SD), the second's
    true mean is ``second_mean`` SDs (0: that part's null is true). Once per arguments: the
    conjunction and the broken any-part rule judge the same draws (frozen Evidence)."""
    rng = np.random.default_rng(29)
    out = []
    for _ in range(reps):
        a, b = rng.normal(-3.0, 1.0, N), rng.normal(second_mean, 1.0, N)
        out.append((t_evidence("a", a, "less", SESOI), t_evidence("b", b, "less", SESOI)))
    return tuple(out)


@pytest.mark.parametrize("rule", ["conjunction", "broken-holm-any"])
def test_conjunction_reproduces_at_most_alpha_when_one_part_fails(rule):
    """One part's null true: the conjunction may say reproduced at most α/2 of the time;
    the any-part rule of decide() says so nearly always (the broken variant)."""
    families = _conjunction_families(0.0)
    decider = decide_all if rule == "conjunction" else decide
    reproduced = float(np.mean([decider(f).verdict == "reproduced" for f in families]))
    if rule == "conjunction":
        assert reproduced <= ALPHA / 2 + 3 * math.sqrt(ALPHA / 2 / REPS), reproduced
    else:
        assert reproduced > 0.9, reproduced


def test_conjunction_contradicted_at_most_alpha_when_no_part_is_against():
    rng = np.random.default_rng(31)
    words = [
        decide_all([t_evidence(k, rng.normal(0.0, 1.0, N), "less", SESOI) for k in "abc"]).verdict
        for _ in range(REPS)
    ]
    assert np.mean(np.array(words) == "contradicted") <= BOUND


def test_conjunction_words_and_roles():
    holds = t_evidence("holds", _noise(1, -2.0, 0.5), "less", SESOI)
    also = t_evidence("also", _noise(2, -3.0, 0.5), "less", SESOI)
    fails = t_evidence("fails", _noise(3, 2.0, 0.5), "less", SESOI)
    unclear = t_evidence("unclear", _noise(4, -0.3, 2.0), "less", SESOI)
    tiny = t_evidence("tiny", _noise(5, 0.0, 0.1), "less", SESOI)
    tiny2 = t_evidence("tiny2", _noise(6, 0.02, 0.1), "less", SESOI)
    d = decide_all([holds, also])
    assert (d.verdict, d.roles) == ("reproduced", ("for", "for"))
    d = decide_all([holds, fails])  # one failed part defeats the conjunction: never mixed
    assert (d.verdict, d.roles) == ("contradicted", ("for", "against"))
    assert decide_all([holds, unclear]).verdict == "inconclusive"
    assert decide([holds, unclear]).verdict == "reproduced"  # the any-part rule would pass it
    assert decide_all([tiny, tiny2]).verdict == "equivalent"
    assert decide_all([holds, tiny]).verdict == "inconclusive"
    # power at level α per part (not α/m): the same part is weaker under decide's α/m
    assert decide_all([unclear, holds]).power[0] > decide([unclear, holds]).power[0]
    with pytest.raises(ValueError, match="at least one part"):
        decide_all([])


def test_logrank_evidence_is_scipys_logrank_with_the_restricted_mean_as_effect():
    events_a, lengths_a = [0, 1, 2, None, 3, 1], [10] * 6
    events_b, lengths_b = [5, None, None, 7, None, 9], [10] * 6
    e = logrank_evidence("a − b", events_a, lengths_a, events_b, lengths_b, "less", 1.0)
    ref = st.logrank(
        st.CensoredData(uncensored=[1, 2, 3, 4, 2], right=[10]),
        st.CensoredData(uncensored=[6, 8, 10], right=[10, 10, 10]),
    )
    assert e.p_value == pytest.approx(ref.pvalue, rel=1e-12)
    # the areas under the step functions by hand: a's S drops at 1 (5/6), 2 (3/6), 3 (2/6),
    # 4 (1/6); b's at 6 (5/6), 8 (4/6), 10; over [0, 10): 1 + 5/6 + 3/6 + 2/6 + 6 * 1/6
    # against 6 + 2 * 5/6 + 2 * 4/6
    rmst_a = Fraction(1) + Fraction(5, 6) + Fraction(3, 6) + Fraction(2, 6) + 6 * Fraction(1, 6)
    rmst_b = 6 + 2 * Fraction(5, 6) + 2 * Fraction(4, 6)
    assert e.estimate == pytest.approx(float(rmst_a - rmst_b), abs=1e-12)
    assert restricted_mean(censored(events_a, lengths_a), 10) == pytest.approx(float(rmst_a))
    assert e.estimate < 0 and "Kaplan–Meier medians 2" in e.test
    assert math.isnan(e.p_equivalence)  # no equivalence form: never "equivalent"
    assert decide([e]).verdict == "reproduced"


def test_logrank_evidence_decides_nothing_without_events_or_runs():
    none = logrank_evidence("x", [None] * 4, [10] * 4, [None] * 4, [10] * 4, "less", 1.0)
    assert math.isnan(none.p_value) and "no run reached the event" in none.test
    few = logrank_evidence("x", [1, 2], [10, 10], [3, 4, 5], [10] * 3, "less", 1.0)
    assert math.isnan(few.p_value) and "n = 2 < 3" in few.test
    assert decide([none]).verdict == "inconclusive"


def test_seeds_needed_for_a_wide_pilot_spread_needs_no_overflow():
    """A pilot SD 20 times the SESOI needs thousands of seeds: the search passes n = 1024,
    where 2**n overflows a float, and still returns the t answer for the sign-flip test."""
    n = seeds_needed(1.0, 20.0, test="signflip")
    assert n == seeds_needed(1.0, 20.0, test="t") and n > 1024
    assert signflip_power(1.0, 20.0, 5000) == pytest.approx(t_power(1.0, 20.0, 5000))
