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

import numpy as np
import pytest

from pmoloc.controllers.costs import (
    COSTS,
    expected_cost_fn,
    expected_quadratic_cost,
    expected_saturating_cost,
    expected_saturating_cost_general,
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
