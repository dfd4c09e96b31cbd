"""Monte-Carlo checks of the closed-form expected costs (``pmoloc.controllers.costs``).

Every closed form is compared with the sample mean of the cost over ``S = 200 000`` seeded
draws of the Gaussian state. Tolerance: 4 standard errors of that mean, the standard error
``sqrt(Var[C] / S)`` taken from the exact second moment (Gaussian identities below), plus 1e-12
relative for round-off. The exact standard error, not the sample's: when the cost's deviation
from 1 is carried by an event rarer than ``1/S`` (mean 1.5 off the target, ``s = 0.22``,
``σc = 0.01``: ``1 − E[C] = 7.9e-12``) the sample shows no spread at all.
"""

from __future__ import annotations

import itertools

import mpmath
import numpy as np
import pytest

from pmoloc.controllers.costs import (
    COSTS,
    cost_rank_fn,
    expected_cost_fn,
    expected_quadratic_cost,
    expected_saturating_cost,
    expected_saturating_cost_general,
    saturating_rank,
)
from pmoloc.errors import ConfigError

S = 200_000  # Monte-Carlo samples per case
K_SE = 4.0  # tolerance in standard errors
TARGET = 0.6  # normalised target angle

MEAN_OFFSETS = [0.0, 0.05, -0.3, 1.5]  # μ − r, normalised
VARIANCES = [0.0, 1e-10, 1e-6, 1e-3, 0.05, 4.0]  # s², normalised: tiny to very large
SIGMA_CS = [0.01, 0.1, 1.0]
GRID = list(itertools.product(MEAN_OFFSETS, VARIANCES, SIGMA_CS))


def saturating(x: np.ndarray, r: float, sigma_c: float) -> np.ndarray:
    return 1.0 - np.exp(-0.5 * (x - r) ** 2 / sigma_c**2)


def quadratic(x: np.ndarray, r: float, sigma_c: float) -> np.ndarray:
    return (x - r) ** 2 / sigma_c**2


def gauss_exp(m, v, k):
    """``E[exp(−½ k d²)]`` for ``d ~ N(m, v)``: ``(1 + k v)^(−½) exp(−½ k m² / (1 + k v))``."""
    a = 1.0 + k * v
    return np.exp(-0.5 * k * m**2 / a) / np.sqrt(a)


def exact_variance(name: str, m: float, v: float, sigma_c: float) -> float:
    """``Var[C]`` for ``x − r ~ N(m, v)``: saturating ``Var[e^(−½ w d²)]``, quadratic
    ``w² Var[d²] = w² (4 m² v + 2 v²)``."""
    w = 1.0 / sigma_c**2
    if name == "saturating":
        return max(gauss_exp(m, v, 2 * w) - gauss_exp(m, v, w) ** 2, 0.0)
    return w**2 * (4 * m**2 * v + 2 * v**2)


def mc_check(cost: np.ndarray, exact: float, variance: float) -> float:
    """Assert ``|mean(cost) − exact| ≤ 4 SE + round-off``; return the error in SE units."""
    estimate = float(cost.mean())
    se = np.sqrt(variance / len(cost))
    tol = K_SE * se + 1e-12 * max(1.0, abs(exact))
    assert abs(estimate - exact) <= tol, (estimate, exact, se, float(cost.std()) / np.sqrt(S))
    return abs(estimate - exact) / se if se > 0 else 0.0


@pytest.fixture(scope="module")
def normal_draws() -> np.ndarray:
    """``S`` standard normal draws (common random numbers for every case)."""
    return np.random.default_rng(20240601).standard_normal(S)


@pytest.mark.parametrize("name", COSTS)
def test_scalar_expected_costs_match_monte_carlo(name: str, normal_draws: np.ndarray) -> None:
    closed = {"saturating": expected_saturating_cost, "quadratic": expected_quadratic_cost}[name]
    cost_of = {"saturating": saturating, "quadratic": quadratic}[name]
    offsets, variances, widths = (np.array(v) for v in zip(*GRID, strict=True))
    mean = TARGET + offsets
    exact = closed(mean, variances, TARGET, widths)  # vectorised over the M = 72 cases
    assert exact.shape == (len(GRID),) and np.isfinite(exact).all()
    for m, v, sc, e in zip(mean, variances, widths, exact, strict=True):
        x = m + np.sqrt(v) * normal_draws
        mc_check(cost_of(x, TARGET, sc), e, exact_variance(name, m - TARGET, v, sc))
    if name == "saturating":
        assert ((exact >= 0) & (exact <= 1)).all()


def test_expected_costs_limits() -> None:
    """Zero variance gives the cost at the mean; the saturating cost's known limits."""
    mean = np.array([0.2, 0.6, 0.65, 1.4])
    for sc in SIGMA_CS:
        np.testing.assert_allclose(
            expected_saturating_cost(mean, np.zeros(4), TARGET, sc), saturating(mean, TARGET, sc)
        )
        np.testing.assert_allclose(
            expected_quadratic_cost(mean, np.zeros(4), TARGET, sc), quadratic(mean, TARGET, sc)
        )
    # at the target: E[C] = 1 − (1 + s²/σc²)^(−½); huge variance -> 1
    s2, sc = 0.03, 0.1
    assert expected_saturating_cost(TARGET, s2, TARGET, sc) == pytest.approx(
        1 - 1 / np.sqrt(1 + s2 / sc**2), rel=1e-14
    )
    assert expected_saturating_cost(TARGET, 1e12, TARGET, sc) == pytest.approx(1.0, abs=1e-6)
    # far from the target the saturating cost falls with variance, the quadratic one rises
    far, vs = TARGET + 0.5, np.array([1e-4, 1e-2, 1e-1])
    assert np.all(np.diff(expected_saturating_cost(far, vs, TARGET, sc)) < 0)
    assert np.all(np.diff(expected_quadratic_cost(far, vs, TARGET, sc)) > 0)


@pytest.mark.parametrize("offset, var, sigma_c", GRID[::5])
def test_general_form_reduces_to_scalar_for_diagonal_covariance(
    offset: float, var: float, sigma_c: float
) -> None:
    mean = np.array([TARGET + offset, 0.37])  # the pressure does not enter the cost
    cov = np.diag([var, 0.02])
    W = np.diag([1.0, 0.0]) / sigma_c**2
    general = expected_saturating_cost_general(mean, cov, np.array([TARGET, 0.9]), W)
    scalar = float(expected_saturating_cost(mean[0], var, TARGET, sigma_c))
    assert general == pytest.approx(scalar, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize(
    "W",
    [
        np.diag([1.0, 0.0]) / 0.1**2,  # the paper's: angle only
        np.array([[2.0, 0.5], [0.5, 1.0]]) / 0.3**2,  # a full weight matrix
    ],
    ids=["angle-only", "full-W"],
)
@pytest.mark.parametrize(
    "cov",
    [
        np.array([[0.01, 0.006], [0.006, 0.02]]),  # correlated, moderate
        np.array([[0.5, -0.3], [-0.3, 0.4]]),  # correlated, large
        np.array([[1e-8, 5e-9], [5e-9, 1e-8]]),  # tiny
    ],
    ids=["moderate", "large", "tiny"],
)
def test_general_form_matches_monte_carlo_full_covariance(W: np.ndarray, cov: np.ndarray) -> None:
    rng = np.random.default_rng(7)
    mean, target = np.array([0.55, 0.3]), np.array([0.6, 0.2])
    x = rng.multivariate_normal(mean, cov, size=S, method="cholesky")
    d = x - target
    cost = 1.0 - np.exp(-0.5 * np.einsum("si,ij,sj->s", d, W, d))
    exact = expected_saturating_cost_general(mean, cov, target, W)
    # Var[C] = E[e²] − E[e]², E[e²] = E[exp(−½ dᵀ(2W)d)] = 1 − (the closed form at 2W)
    second = 1.0 - expected_saturating_cost_general(mean, cov, target, 2 * W)
    mc_check(cost, exact, max(second - (1.0 - exact) ** 2, 0.0))


def test_expected_cost_fn_selects_by_name_and_rejects_unknown() -> None:
    assert expected_cost_fn("saturating") is expected_saturating_cost
    assert expected_cost_fn("quadratic") is expected_quadratic_cost
    with pytest.raises(ConfigError, match="controller.cost") as info:
        expected_cost_fn("absolute")
    assert info.value.key == "controller.cost"
    assert "'absolute'" in str(info.value) and "saturating" in str(info.value)


# ----------------------------------------------------------------------------- the ranking
SPAN = 130.0  # deg: actuator A's angle range, the normalisation of the controller's cost


def test_far_candidates_stay_distinguishable_at_a_narrow_cost_width() -> None:
    """At σc = 0.01, candidates 40° and 20° from the target (listed in that order): E[C]
    rounds to exactly 1.0 for both, so its argmin takes the first; the rank keeps them apart
    and takes the nearer."""
    sc, r = 0.01, 0.4
    mean = r + np.array([40.0, 20.0]) / SPAN
    var = np.full(2, (0.25 / SPAN) ** 2)  # the sensor's noise
    ec = expected_saturating_cost(mean, var, r, sc)
    assert ec[0] == ec[1] == 1.0  # the tie the old ranking broke by position
    rank = cost_rank_fn("saturating")(mean, var, r, sc)
    assert np.isfinite(rank).all() and rank[1] < rank[0]
    assert int(np.argmin(rank)) == 1
    # the same over a grid of far candidates: the rank orders them by distance
    far = r + np.linspace(60.0, 12.0, 25) / SPAN
    rank = saturating_rank(far, np.full(25, 1e-6), r, sc)
    assert np.all(np.diff(rank) < 0) and int(np.argmin(rank)) == 24


@pytest.mark.parametrize("offset, var, sigma_c", GRID)
def test_rank_is_minus_log_one_minus_expected_cost(offset: float, var: float, sigma_c: float):
    """``rank = −log(1 − E[C])`` against a 50-digit evaluation of the closed form; the
    forward error is that of a few float64 operations on the rank's terms: each of ``½ log a``
    and ``½ w d²/a`` to ~4 ulp of itself, so 8 eps of their sum (both are ≥ 0)."""
    m, r = TARGET + offset, TARGET
    got = float(saturating_rank(np.array(m), np.array(var), r, sigma_c))
    with mpmath.workdps(50):
        w = 1 / mpmath.mpf(sigma_c) ** 2
        a = 1 + mpmath.mpf(var) * w
        d = mpmath.mpf(m) - mpmath.mpf(r)
        ref = mpmath.log(a) / 2 + w * d**2 / (2 * a)
    assert abs(got - float(ref)) <= 8 * np.finfo(float).eps * float(ref) + 1e-300
    # and E[C] = −expm1(−rank) agrees with the closed form wherever that is not rounded to 1
    ec = float(expected_saturating_cost(np.array(m), np.array(var), r, sigma_c))
    assert -np.expm1(-got) == pytest.approx(ec, rel=1e-12, abs=4 * np.finfo(float).eps)


@pytest.mark.parametrize("offset, var, sigma_c", [g for g in GRID if g[0] != 1.5 or g[2] == 1.0])
def test_rank_matches_monte_carlo(offset, var, sigma_c, normal_draws) -> None:
    """``exp(−rank) = E[exp(−½ w (x − r)²)]``, the sample mean over the draws (4 exact SE);
    the cases whose ``1 − E[C]`` is carried by events rarer than ``1/S`` are left out."""
    m = TARGET + offset
    x = m + np.sqrt(var) * normal_draws
    rank = float(saturating_rank(np.array(m), np.array(var), TARGET, sigma_c))
    mc_check(
        1.0 - saturating(x, TARGET, sigma_c),
        float(np.exp(-rank)),
        exact_variance("saturating", offset, var, sigma_c),
    )


@pytest.mark.parametrize("sigma_c", [0.05, 0.1, 0.2, 0.5, 1.0])
def test_rank_chooses_as_the_expected_cost_where_it_does_not_tie(sigma_c: float) -> None:
    """At the cost widths the figures use, the rank's argmin is E[C]'s wherever E[C]'s
    minimum is unique: 2000 seeded candidate sets of 120 predictions each, near and far."""
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(2000):
        mean = rng.uniform(0.0, 1.0, 120)
        var = rng.uniform(0.0, 0.05, 120) ** 2
        r = float(rng.uniform(0.0, 1.0))
        ec = expected_saturating_cost(mean, var, r, sigma_c)
        if np.count_nonzero(ec == ec.min()) > 1:
            continue
        checked += 1
        assert int(np.argmin(saturating_rank(mean, var, r, sigma_c))) == int(np.argmin(ec))
    assert checked > 1900


def test_rank_fn_selects_by_name_and_rejects_unknown() -> None:
    assert cost_rank_fn("saturating") is saturating_rank
    assert cost_rank_fn("quadratic") is expected_quadratic_cost  # it does not saturate
    with pytest.raises(ConfigError, match="controller.cost"):
        cost_rank_fn("absolute")
