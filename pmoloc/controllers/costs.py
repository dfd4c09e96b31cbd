"""Expected costs of a Gaussian state (paper Section III, docs/method.md).

The target penalises the angle only: ``W = diag(1, 0) / sigma_c²`` in normalised units, and
the predictive covariance is diagonal, so both expectations reduce to the angle's mean ``μ``
and variance ``s²`` (normalised):

* saturating, ``C = 1 − exp(−½ w (x − r)²)`` with ``w = 1/sigma_c²``:
  ``E[C] = 1 − (1 + s² w)^(−½) · exp(−½ w (μ − r)² / (1 + s² w))``;
* quadratic, ``C = w (x − r)²``: ``E[C] = w (μ − r)² + w s²``.

Both are the general formulas of docs/method.md with ``det(I + ΣW) = 1 + s² w`` and
``W (I + ΣW)⁻¹ = diag(w / (1 + s² w), 0)``. ``tests/test_costs.py`` checks them against
Monte-Carlo sampling.

The controller ranks candidates by :func:`cost_rank_fn`, not by ``E[C]`` itself. For the
saturating cost ``E[C] = 1 − e^(−q)`` with ``q = ½ log(1 + s² w) + ½ w (μ − r)² / (1 + s² w)``
(:func:`saturating_rank`, ``= −log(1 − E[C])``); ``E[C]`` rounds to exactly 1.0 once
``e^(−q)`` falls below half an ulp of 1 (``q > 36.7``: at ``σc = 0.01`` and a small
variance, every candidate more than ~11° from the target on a 130° range), and an ``argmin``
over a set of 1.0s returns the first candidate whatever its distance. ``q`` is a monotone
transform of ``E[C]``, so the ranking is the same wherever ``E[C]`` did not round to a tie,
and far candidates stay ordered by their distance. The quadratic cost does not saturate: its
rank is ``E[C]``.
"""

from __future__ import annotations

import numpy as np

COSTS = ("saturating", "quadratic")


def expected_saturating_cost(
    mean: np.ndarray, var: np.ndarray, target: float, sigma_c: float
) -> np.ndarray:
    """``E[1 − exp(−(x − r)² / (2 σc²))]`` for ``x ~ N(mean, var)``, elementwise (``M``)."""
    w = 1.0 / sigma_c**2
    a = 1.0 + var * w
    return 1.0 - np.exp(-0.5 * w * (mean - target) ** 2 / a) / np.sqrt(a)


def expected_quadratic_cost(
    mean: np.ndarray, var: np.ndarray, target: float, sigma_c: float
) -> np.ndarray:
    """``E[(x − r)² / σc²]`` for ``x ~ N(mean, var)``, elementwise (``M``)."""
    w = 1.0 / sigma_c**2
    return w * ((mean - target) ** 2 + var)


def saturating_rank(mean: np.ndarray, var: np.ndarray, target: float, sigma_c: float) -> np.ndarray:
    """``−log(1 − E[C])`` of the saturating cost, elementwise: ``½ log(1 + s² w) +
    ½ w (μ − r)² / (1 + s² w)``, increasing with ``E[C]`` and finite where ``E[C]`` rounds
    to 1 (``E[C] = −expm1(−rank)``)."""
    w = 1.0 / sigma_c**2
    sw = var * w
    # log1p: a small s² w is where log(1 + s² w) would lose its digits to the rounding of 1 +
    return 0.5 * np.log1p(sw) + 0.5 * w * (mean - target) ** 2 / (1.0 + sw)


def cost_rank_fn(name: str):
    """The function whose ``argmin`` over candidates is the controller's choice for the cost
    ``name``: a monotone transform of its expected cost that does not saturate."""
    return {"saturating": saturating_rank, "quadratic": expected_quadratic_cost}[_check_name(name)]


def _check_name(name: str) -> str:
    if name not in COSTS:
        from pmoloc.errors import ConfigError

        raise ConfigError("controller.cost", f"expected one of {COSTS}, got {name!r}")
    return name


def expected_cost_fn(name: str):
    """The expected-cost function called ``name`` (one of :data:`COSTS`)."""
    try:
        return {"saturating": expected_saturating_cost, "quadratic": expected_quadratic_cost}[name]
    except KeyError:
        from pmoloc.errors import ConfigError

        raise ConfigError("controller.cost", f"expected one of {COSTS}, got {name!r}") from None


def expected_saturating_cost_general(
    mean: np.ndarray, cov: np.ndarray, target: np.ndarray, W: np.ndarray
) -> float:
    """The full-matrix form ``1 − det(I + ΣW)^(−½) exp(−½ δᵀ W (I + ΣW)⁻¹ δ)`` (one state).

    Used by the tests and by controllers whose predictive covariance is not diagonal.
    """
    n = len(mean)
    A = np.eye(n) + cov @ W
    d = np.asarray(mean) - np.asarray(target)
    return float(1.0 - np.exp(-0.5 * d @ W @ np.linalg.solve(A, d)) / np.sqrt(np.linalg.det(A)))
