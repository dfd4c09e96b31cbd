"""Tests of the decision cache (``pmoloc.models.decision``): the continuous control expansion
must reproduce the direct GP prediction for any candidate set, drawn anew or fixed.

"Direct" is the GP's formula evaluated as written (:func:`direct`: the ``M x N`` kernel from
elementwise differences, ``M`` right-hand sides), and, for fitted hyperparameters, also the
model's own generic path (:meth:`GPDynamicsModel.predict_normalised`). The decision cache
must match to 1e-8 relative: mean errors relative to the largest mean of the candidate set,
variance errors elementwise (noise included). Measured: ~1e-10 (mean) and ~1e-9 (variance),
the level at which two direct computations disagree (the variance's cancellation,
``sf² − k*ᵀK⁻¹k*`` at signal-to-noise ratios up to 1e3, amplifies rounding). For short
lengthscales the generic path is not a reference at that level: its squared distances
``|a|² + |b|² − 2a·b`` of inputs scaled by ``1/ℓ`` lose ``eps |z/ℓ|²`` (variance errors
2e-8 at ``ℓ = 0.03``, 7e-7 at ``ℓ = 0.005``).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_gp import make_data, new_model, prediction_rounding

from pmoloc.models.decision import TOL, ControlExpansion, DecisionCache
from pmoloc.models.gp import GPDynamicsModel, Hypers

RTOL = 1e-8
U_RANGE = (0.0, 120.0)


def direct(model: GPDynamicsModel, x: np.ndarray, U: np.ndarray, outputs=(0, 1)):
    """Normalised mean and variance for state ``x`` and controls ``U`` (``M x 1``) by the GP's
    formula as written: ``ks`` from elementwise differences, ``V = L⁻¹ ksᵀ``, ``mean = Vᵀβ``,
    ``var = sf² − |V|² + sn²`` (a model without appended points)."""
    assert model.block is None
    Z, L, T = model.train_inputs, model.chol, model.train_targets
    Zs = torch.as_tensor(model.normalise_inputs(np.broadcast_to(x, (len(U), model.nx)), U))
    mean, var = np.empty((len(U), len(outputs))), np.empty((len(U), len(outputs)))
    for j, e in enumerate(outputs):
        d = (((Zs[:, None, :] - Z[None]) / model.lengthscales[e]) ** 2).sum(-1)
        ks = model.signal_var[e] * torch.exp(-0.5 * d)  # M x N
        V = torch.linalg.solve_triangular(L[e], ks.T, upper=False)
        beta = torch.linalg.solve_triangular(L[e], T[e][:, None], upper=False)[:, 0]
        mean[:, j] = (V.T @ beta).numpy()
        var[:, j] = (model.signal_var[e] - (V * V).sum(0) + model.noise_var[e]).numpy()
    return mean, var


def relative_errors(model: GPDynamicsModel, x: np.ndarray, U: np.ndarray, outputs=(0, 1), ref=None):
    """Max relative errors of mean and variance of the decision cache against ``ref`` (the
    mean and variance of the direct prediction; default :func:`direct`)."""
    m1, v1 = model.predict_at_state(x, U, outputs)
    m2, v2 = direct(model, x, U, outputs) if ref is None else ref
    assert np.isfinite(m1).all() and (v1 > 0).all()
    em = (np.abs(m1 - m2).max(0) / np.abs(m2).max(0)).max()
    return float(em), float((np.abs(v1 - v2) / v2).max())


def generic(model: GPDynamicsModel, x: np.ndarray, U: np.ndarray, outputs=(0, 1)):
    """The model's own generic path (``M`` states), normalised."""
    X = np.broadcast_to(x, (len(U), model.nx))
    return model.predict_normalised(model.normalise_inputs(X, U), outputs)


def states(X: np.ndarray, rng: np.random.Generator, k: int = 3) -> list[np.ndarray]:
    """``k`` states of the data (the posterior is sharpest there) and two anywhere."""
    picks = [X[i] for i in rng.choice(len(X), k, replace=False)]
    return picks + [rng.uniform([0.0, 0.0], [130.0, 120.0]) for _ in range(2)]


def with_control_lengthscale(model: GPDynamicsModel, data, ls: float, **config):
    """A model with ``model``'s hyperparameters except the control lengthscale ``ls``
    (normalised), factorised on ``data`` (no re-learning: ``refit_iters=0``)."""
    h = model.hypers
    log_ls = h.log_ls.clone()
    log_ls[:, model.nx :] = float(np.log(ls))
    frozen = new_model(refit_iters=0, **config)
    frozen.hypers = Hypers(log_ls, h.log_sf2.clone(), h.log_sn2.clone())
    frozen.fit(*data)
    expected = torch.full((2, 1), ls, dtype=torch.float64)
    torch.testing.assert_close(frozen.lengthscales[:, model.nx :], expected)
    return frozen


@pytest.fixture(scope="module", params=[50, 300, 1000])
def fitted(request):
    N = request.param
    data = make_data(N, seed=N)
    model = new_model(max_points=None)
    model.fit(*data)
    return model, data


# ----------------------------------------------------------------------------- exactness
def test_random_candidates_match_the_direct_prediction(fitted) -> None:
    model, (X, _, _) = fitted
    rng = np.random.default_rng(len(X))
    for x in states(X, rng):
        U = rng.uniform(*U_RANGE, (500, 1))  # drawn anew for every state
        assert [model.decisions.path(e, len(U)) for e in (0, 1)] == ["expansion"] * 2
        for ref in (None, generic(model, x, U)):
            em, ev = relative_errors(model, x, U, ref=ref)
            assert em <= RTOL and ev <= RTOL, (len(X), em, ev)
    for e in (0, 1):
        exp = model.decisions.expansion(e)
        assert exp.bound <= TOL and exp.rank <= exp.degree <= 40


@pytest.mark.parametrize("ls", [0.03, 0.1, 3.0])
def test_short_and_long_control_lengthscales(fitted, ls: float) -> None:
    model, data = fitted
    short = with_control_lengthscale(model, data, ls, max_points=None)
    exp = short.decisions.expansion(0)
    assert exp is not None and exp.bound <= TOL
    rng = np.random.default_rng(7)
    for x in states(data[0], rng, k=2):
        U = rng.uniform(*U_RANGE, (2000, 1))
        if len(data[0]) >= 300:  # at N = 50, ℓ = 0.03: r = N, and M = 2000 prefer N solves
            assert short.decisions.path(0, len(U)) == "expansion"
        em, ev = relative_errors(short, x, U)
        assert em <= RTOL and ev <= RTOL, (ls, em, ev)


def test_appended_points_are_covered() -> None:
    """Rank-one appends: the decision cache of the fit plus the exact appended block equals
    the direct path on the same model and a factorisation on all points."""
    X, U, Y = make_data(340, seed=8)
    U = np.round(U)  # commands at the valve's resolution, as in the loop
    model = new_model(max_points=None)
    model.fit(X[:300], U[:300], Y[:300])
    model.prepare_candidates(outputs=(0, 1))
    for k in range(300, 340):
        assert model.append(X[k], U[k], Y[k])
    ref = new_model(max_points=None, refit_iters=0)
    ref.hypers = model.hypers
    ref.fit(X, U, Y)
    rng = np.random.default_rng(3)
    for x in (X[335], X[20], np.array([65.0, 40.0])):
        Uc = rng.uniform(*U_RANGE, (600, 1))
        assert model.decisions.path(0, len(Uc)) == "expansion"
        for reference in (generic(model, x, Uc), direct(ref, x, Uc)):
            em, ev = relative_errors(model, x, Uc, ref=reference)
            assert em <= RTOL and ev <= RTOL, (em, ev)
        (m1, v1), (m2, v2) = model.predict(x, Uc), ref.predict(x, Uc)
        dm, dv = prediction_rounding(ref, np.tile(x, (len(Uc), 1)), Uc)  # deg, kPa
        assert np.all(np.abs(m1 - m2) <= dm) and np.all(np.abs(v1 - v2) <= dv)


def test_the_grid_is_a_fixed_candidate_set_of_the_same_path(fitted) -> None:
    model, (X, _, _) = fitted
    grid = np.linspace(*U_RANGE, 121)[:, None]
    model.prepare_candidates(grid, outputs=(0,))
    cand = model.decisions.candidates
    P = cand.P[0]
    for x in X[:3]:
        mean, var = model.predict_at_state(x, grid, (0,))
        assert model.decisions.candidates is cand and cand.P[0] is P  # reused, not rebuilt
        em, ev = relative_errors(model, x, grid, (0,))
        assert em <= RTOL and ev <= RTOL
        fresh = DecisionCache(model).predict(x, grid.copy(), (0,))
        np.testing.assert_array_equal(mean, fresh[0])  # deterministic, cached or not
        np.testing.assert_array_equal(var, fresh[1])


# ----------------------------------------------------------------------------- the expansion
def test_degree_adapts_to_the_lengthscale_within_the_tolerance() -> None:
    rng = np.random.default_rng(0)
    u = rng.uniform(0.0, 1.0, 400)
    probe = np.concatenate([[0.0, 1.0], rng.uniform(0.0, 1.0, 3000)])
    degrees = []
    for ls in (3.0, 0.3, 0.1, 0.03, 0.02):
        exp = ControlExpansion.build(u, ls)
        assert exp is not None and exp.bound <= TOL
        b = np.exp(-0.5 * ((probe[:, None] - u[None, :]) / ls) ** 2)
        err = np.abs(exp.basis(probe) @ exp.Q - b).max()
        assert err <= 2 * TOL, (ls, err)  # measured at the nodes, holds on the whole range
        degrees.append(exp.degree)
    assert degrees == sorted(degrees) and degrees[0] < 15 and degrees[-1] > 150, degrees


def test_fallback_to_the_direct_path(fitted) -> None:
    model, data = fitted
    X = data[0]
    x = X[0]
    rng = np.random.default_rng(1)
    U = rng.uniform(*U_RANGE, (400, 1))
    # a lengthscale too short for max_degree terms
    tiny = with_control_lengthscale(model, data, 0.005, max_points=None)
    assert ControlExpansion.build(tiny.factor.Z[:, 2].numpy(), 0.005) is None
    assert tiny.decisions.expansion(0) is None and tiny.decisions.path(0, len(U)) == "direct"
    em, ev = relative_errors(tiny, x, U)
    assert em <= RTOL and ev <= RTOL
    # a tolerance rounding cannot meet, a tight degree cap
    u = X[:, 0] / 130.0
    assert ControlExpansion.build(u, 0.3, tol=1e-17) is None
    assert ControlExpansion.build(u, 0.1, max_degree=20) is None
    # few candidates: the direct path is cheaper (and builds nothing)
    fresh = DecisionCache(model)
    assert fresh.path(0, 4) == "direct" and fresh.expanded == ()
    # candidates outside the control range: no extrapolation
    outside = np.vstack([U, [[130.0]]])
    model.predict_at_state(x, outside, (0,))
    assert model.decisions.candidates.P == {}
    em, ev = relative_errors(model, x, outside)
    assert em <= RTOL and ev <= RTOL


def test_cache_follows_each_fit() -> None:
    X, U, Y = make_data(120, seed=4)
    model = new_model()
    model.fit(X[:100], U[:100], Y[:100])
    first = model.decisions
    model.fit(X, U, Y)
    assert model.decisions is not first and model.decisions is model.decisions
    em, ev = relative_errors(model, X[5], np.linspace(*U_RANGE, 300)[:, None])
    assert em <= RTOL and ev <= RTOL
