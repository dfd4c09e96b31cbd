"""Tests of the sparse (FITC) view of a GP for fast moment matching (``pmoloc.models.fitc``).

* the marginal likelihood through the ``m x m`` factors equals the dense formula;
* with every training input as an inducing input, FITC is the exact GP (its moments too);
* fitting the inducing inputs lowers the marginal likelihood, deterministically;
* with 20 inducing inputs, the moments of a 300-point GP over a 5-step horizon stay close
  to the exact GP's (``tests/test_mpc.py`` checks the closed loop).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from test_mpc import mpc
from test_pmoloc import plant_next

from pmoloc.models.fitc import farthest_points, fit_inducing, fitc_nlml, fitc_posterior
from pmoloc.models.moments import SEPosterior, se_moments_batch

DT = torch.float64


def _data(n: int, seed: int, noise: float = 1.0):
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(0, 130, n), rng.uniform(0, 120, n)])
    U = rng.uniform(0, 120, (n, 1))
    return X, U, plant_next(X, U) + rng.normal(0.0, noise, (n, 2))


def test_nlml_equals_the_dense_formula():
    """``−log N(y; 0, Q_nn + diag(K_nn − Q_nn) + σn² I)``, summed over two outputs, with the
    ``N x N`` covariance formed and factorised directly."""
    g = torch.Generator().manual_seed(0)
    N, m, D = 60, 8, 3
    X, Z = torch.rand(N, D, generator=g, dtype=DT), torch.rand(m, D, generator=g, dtype=DT)
    T = torch.randn(2, N, generator=g, dtype=DT)
    ls = torch.tensor([[0.3, 0.5, 0.4], [0.6, 0.2, 0.7]], dtype=DT)
    sf2, sn2 = torch.tensor([0.8, 1.3], dtype=DT), torch.tensor([0.05, 0.02], dtype=DT)
    total = 0.0
    for e in range(2):

        def k(A, B, e=e):
            return sf2[e] * torch.exp(-0.5 * torch.cdist(A / ls[e], B / ls[e]) ** 2)

        Kmm, Kmn = k(Z, Z), k(Z, X)
        Qnn = Kmn.T @ torch.linalg.solve(Kmm, Kmn)
        cov = Qnn + torch.diag(sf2[e] - Qnn.diagonal()) + sn2[e] * torch.eye(N, dtype=DT)
        y = T[e]
        total += 0.5 * (
            y @ torch.linalg.solve(cov, y) + torch.logdet(cov) + N * math.log(2 * math.pi)
        )
    assert float(fitc_nlml(Z, X, T, ls, sf2, sn2)) == pytest.approx(float(total), rel=1e-10)


def _toy_model(N: int, seed: int) -> SimpleNamespace:
    """What the FITC functions read of a fitted model: data and hyperparameters."""
    g = torch.Generator().manual_seed(seed)
    return SimpleNamespace(
        train_inputs=torch.rand(N, 3, generator=g, dtype=DT),
        train_targets=torch.randn(2, N, generator=g, dtype=DT),
        lengthscales=torch.tensor([[0.3, 0.5, 0.4], [0.6, 0.25, 0.7]], dtype=DT),
        signal_var=torch.tensor([0.8, 1.3], dtype=DT),
        noise_var=torch.tensor([0.05, 0.02], dtype=DT),
        config=SimpleNamespace(jitter=1e-9, max_jitter=1e-2),
    )


def test_every_input_inducing_is_the_exact_gp():
    """Inducing inputs = the training inputs: ``Q_nn = K_nn``, so FITC's weights, "inverse"
    and moments are the exact GP's (at uncertain inputs too): ``β = (K + σn² I)⁻¹ y``,
    ``K_mm⁻¹ − B⁻¹ = (K + σn² I)⁻¹``."""
    model = _toy_model(25, seed=1)
    X, T, ls = model.train_inputs, model.train_targets, model.lengthscales
    K = model.signal_var[:, None, None] * torch.exp(
        -0.5 * torch.cdist(X / ls[:, None], X / ls[:, None]) ** 2
    )
    K = K + model.noise_var[:, None, None] * torch.eye(25, dtype=DT)
    K_inv = torch.linalg.inv(K)
    exact = SEPosterior(X, (K_inv @ T[..., None])[..., 0], ls, model.signal_var, K_inv=K_inv)
    sparse = fitc_posterior(model, X)
    # Rounding (first order, Higham Thms 10.4 and 14.5): the exact route inverts K to within
    # γ_{3N+1} κ(K) ‖K⁻¹‖; FITC forms K_mm⁻¹ − B⁻¹ from Cholesky factors of K_mm (no noise:
    # κ ~1e4 here) and of B ⪰ K_mm, each to within γ_{3N+1} κ(K_mm) ‖K_mm⁻¹‖; β = (·)⁻¹ y
    # inherits those times ‖y‖.
    u = np.finfo(float).eps / 2
    g = 3 * 26 * u / (1 - 3 * 26 * u)
    K_mm = K - model.noise_var[:, None, None] * torch.eye(25, dtype=DT)
    norm = torch.linalg.matrix_norm
    for e in range(2):
        exact_route = torch.linalg.cond(K[e]) * norm(K_inv[e], 2)
        fitc_route = 2 * torch.linalg.cond(K_mm[e]) * norm(torch.linalg.inv(K_mm[e]), 2)
        bound = g * (exact_route + fitc_route)
        dK = norm(sparse.K_inv[e] - exact.K_inv[e], 2)
        assert dK <= bound, (e, dK, bound)
        dB = torch.linalg.vector_norm(sparse.beta[e] - exact.beta[e])
        assert dB <= bound * torch.linalg.vector_norm(T[e]), (e, dB)
    rng = np.random.default_rng(2)
    m = rng.uniform(0.1, 0.9, (5, 3))
    S = np.zeros((5, 3, 3))
    S[:, :2, :2] = np.diag([2e-3, 1e-3])
    got = se_moments_batch(m, S, sparse.inputs.numpy(), sparse.beta.numpy(), sparse.pre)
    want = se_moments_batch(m, S, exact.inputs.numpy(), exact.beta.numpy(), exact.pre)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-11)


def test_fitting_lowers_the_likelihood_and_is_deterministic():
    model = mpc(_data(200, seed=3), horizon=2, propagation="mm").model
    X, T = model.train_inputs, model.train_targets
    args = (X, T, model.lengthscales, model.signal_var, model.noise_var)
    scale = model.lengthscales.prod(0) ** 0.5
    start = X[farthest_points((X / scale).numpy(), 12)]
    Z = fit_inducing(model, 12)
    assert Z.shape == (12, 3)
    assert float(fitc_nlml(Z, *args)) < float(fitc_nlml(start, *args)) - 1.0
    assert torch.equal(Z, fit_inducing(model, 12))


def test_twenty_inducing_inputs_keep_the_horizon_moments():
    """Five moment-matched steps of a fixed sequence from a known state, through the exact GP
    (300 points) and through FITC with 20 inducing inputs: the angle's mean within 0.05 of the
    exact standard deviation, its variance within 15 % (measured: 0.005 sd; the variance
    FITC's usual few per cent high, at most 8 %; 17 % with 12 inducing inputs)."""
    data = _data(300, seed=4)
    x = np.array([40.0, 50.0])
    U = np.array([[80.0, 80.0, 30.0, 30.0, 100.0]])
    steps = {}
    for inducing in (None, 20):
        c = mpc(data, horizon=5, propagation="mm", inducing=inducing)
        predicted = c.predict_trajectory(x, U, (0, 1))
        steps[inducing] = [(float(m[0]), float(v[0])) for m, v in predicted]
    for (m1, v1), (m2, v2) in zip(steps[None], steps[20], strict=True):
        assert abs(m2 - m1) < 0.05 * math.sqrt(v1), (m1, m2, v1)
        assert abs(v2 - v1) < 0.15 * v1, (v1, v2)
