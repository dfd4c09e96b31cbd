"""Tests of the GP dynamics model (``pmoloc.models.gp``, docs/method.md).

The model is checked against a known smooth plant, against GPyTorch (objective, gradient,
trainer and predictive distribution), against finite differences, and on degenerate data.
All data are seeded; everything is float64.
"""

from __future__ import annotations

import math

import gpytorch
import numpy as np
import pytest
import torch

from pmoloc.errors import ConfigError, ModelError
from pmoloc.models.gp import GPConfig, GPDynamicsModel, Hypers

X_LOW, X_HIGH = np.array([0.0, 0.0]), np.array([130.0, 120.0])  # angle deg, pressure kPa
U_LOW, U_HIGH = np.array([0.0]), np.array([120.0])  # valve command, kPa
NOISE_SD = np.array([0.5, 0.5])  # measurement noise of the synthetic plant: deg, kPa


def true_next(X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """A smooth known plant: ``N x nx`` states, ``N x nu`` controls -> ``N x nx`` next states."""
    angle, pressure, u = X[:, 0], X[:, 1], U[:, 0]
    static = 130.0 * (1.0 - np.exp(-1.5 * u / 120.0)) / (1.0 - np.exp(-1.5))
    return np.column_stack(
        [
            angle + 0.5 * (static - angle) + 5.0 * np.sin(angle / 40.0),
            pressure + 0.7 * (u - pressure),
        ]
    )


def make_data(n: int, seed: int, noisy: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` random transitions of :func:`true_next` (states and controls uniform in range)."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(X_LOW, X_HIGH, (n, 2))
    U = rng.uniform(U_LOW, U_HIGH, (n, 1))
    Y = true_next(X, U)
    if noisy:
        Y = Y + rng.normal(0.0, NOISE_SD, (n, 2))
    return X, U, Y


def new_model(**config) -> GPDynamicsModel:
    return GPDynamicsModel(X_LOW, X_HIGH, U_LOW, U_HIGH, GPConfig(**config))


def gpytorch_predict(model: GPDynamicsModel, X: np.ndarray, U: np.ndarray):
    """Predictive mean and variance (noise included) of the next state through GPyTorch."""
    gp = model.to_gpytorch()
    Z = torch.as_tensor(model.normalise_inputs(X, U))
    Zb = Z.unsqueeze(0).expand(model.E, *Z.shape)
    with (
        torch.no_grad(),
        gpytorch.settings.max_cholesky_size(10**9),
        gpytorch.settings.fast_pred_var(False),
    ):
        out = gp.likelihood(gp(Zb))
    mean = X + out.mean.T.numpy() * model.x_scale
    return mean, out.variance.T.numpy() * model.x_scale**2


@pytest.fixture(scope="module")
def train():
    return make_data(150, seed=0)


@pytest.fixture(scope="module")
def held_out():
    return make_data(400, seed=1)


@pytest.fixture(scope="module")
def fitted(train) -> GPDynamicsModel:
    model = new_model()
    model.fit(*train)
    return model


@pytest.fixture(scope="module")
def fitted_gpytorch(train) -> GPDynamicsModel:
    model = new_model(trainer="gpytorch")
    model.fit(*train)
    return model


def assert_sane(model: GPDynamicsModel, X: np.ndarray, U: np.ndarray) -> None:
    """Finite predictions, positive variances, finite NLL, hyperparameters inside the curb."""
    mean, var = model.predict(X, U)
    assert np.isfinite(mean).all() and np.isfinite(var).all()
    assert (var > 0).all()
    assert math.isfinite(model.last_nll)
    assert (model.noise_var >= model.config.noise_floor).all()
    ratio = (model.lengthscales / torch.exp(model.objective.log_spread)).numpy()
    curb = model.config.lengthscale_curb
    assert (ratio <= 1.1 * curb).all() and (ratio >= 1 / (1.1 * curb)).all(), ratio
    snr = torch.sqrt(model.signal_var / model.noise_var).numpy()
    assert (snr <= 1.1 * model.config.snr_curb).all(), snr


# ----------------------------------------------------------------------------- accuracy
def test_recovers_known_function_within_predictive_error(fitted, held_out) -> None:
    X, U, Y = held_out
    mean, var = fitted.predict(X, U)
    z = (Y - mean) / np.sqrt(var)
    for e in range(2):  # angle, pressure
        assert abs(z[:, e].mean()) < 0.2, z[:, e].mean()  # standard error of the mean: 0.05
        assert 0.5 <= np.sqrt(np.mean(z[:, e] ** 2)) <= 2.0
        assert np.mean(np.abs(z[:, e]) < 3.0) >= 0.95
    rmse = np.sqrt(np.mean((Y - mean) ** 2, axis=0))
    signal = (Y - X).std(0)  # the target's spread: ~26 deg, ~34 kPa
    assert (rmse < 0.05 * signal).all(), (rmse, signal)
    # the posterior mean is closer to the noise-free plant than the noise level
    rmse_f = np.sqrt(np.mean((true_next(X, U) - mean) ** 2, axis=0))
    assert (rmse_f < NOISE_SD).all(), rmse_f
    # and the predictive variance is about the noise variance plus a little model error
    assert (np.sqrt(var).mean(0) < 2 * NOISE_SD).all()
    assert_sane(fitted, X, U)


# ----------------------------------------------------------------------------- degenerate data
def test_finite_on_exact_and_near_duplicates() -> None:
    X, U, Y = make_data(100, seed=2)
    Xd, Ud, Yd = (np.repeat(a, 5, axis=0) for a in (X, U, Y))  # N = 500, every point x5
    exact = new_model()
    exact.fit(Xd, Ud, Yd)
    assert_sane(exact, X, U)

    rng = np.random.default_rng(3)
    Xn = Xd * (1.0 + 1e-12 * rng.standard_normal(Xd.shape))
    Un = Ud * (1.0 + 1e-12 * rng.standard_normal(Ud.shape))
    near = new_model()
    near.fit(Xn, Un, Yd)
    assert_sane(near, X, U)

    # 1e-12 perturbations change nothing that matters, and both fit the data
    (m1, v1), (m2, v2) = exact.predict(X, U), near.predict(X, U)
    np.testing.assert_allclose(m1, m2, atol=1e-3)
    np.testing.assert_allclose(v1, v2, rtol=1e-3)
    assert (np.sqrt(np.mean((m1 - Y) ** 2, axis=0)) < 2 * NOISE_SD).all()


@pytest.mark.parametrize(
    "target",
    ["no change", "constant change", "constant next state"],
)
def test_finite_on_constant_targets(target: str) -> None:
    X, U, _ = make_data(100, seed=4)
    Y = {
        "no change": X.copy(),  # all-zero normalised targets
        "constant change": X + np.array([3.0, -2.0]),
        "constant next state": np.broadcast_to([50.0, 60.0], X.shape).copy(),
    }[target]
    model = new_model()
    model.fit(X, U, Y)
    Xq, Uq, _ = make_data(30, seed=5)
    assert_sane(model, Xq, Uq)
    if target != "constant next state":  # inside the data the prediction is the constant
        mean, _ = model.predict(X[:30], U[:30])
        np.testing.assert_allclose(mean, Y[:30], atol=0.05)


# ----------------------------------------------------------------------------- objective
def _theta_points(model: GPDynamicsModel) -> dict[str, torch.Tensor]:
    """Hyperparameters to test the objective at: cold start, a random point, the optimum,
    and a point where both curb penalties are active."""
    default = model.objective.default_hypers().flat()
    gen = torch.Generator().manual_seed(0)
    curbed = default.clone()
    E, D = model.E, model.D
    curbed[0] = model.objective.log_spread[0] + 1.1 * math.log(model.config.lengthscale_curb)
    curbed[E * D] = curbed[-E] + 2.0 * 1.05 * math.log(model.config.snr_curb)  # SNR ~ 1400
    return {
        "default": default,
        "random": default + 0.3 * torch.randn(default.shape, generator=gen),
        "optimum": model.hypers.flat().clone(),
        "curbed": curbed,
    }


def test_analytic_objective_matches_gpytorch(fitted) -> None:
    points = _theta_points(fitted)
    pen, _ = fitted.objective.penalty(Hypers.unflat(points["curbed"], fitted.E, fitted.D))
    assert pen > 1.0  # the last point does exercise the curb
    for name, theta in points.items():
        va, ga = fitted.objective.analytic(theta)
        vg, gg = fitted.objective.gpytorch(theta)
        assert va == pytest.approx(vg, rel=1e-5, abs=1e-5), name
        # gradients within 1e-4 of their scale: at the optimum (gradient ~1e-6) the jitter
        # (next test) shifts the noise component by ~3e-5
        scale = max(1.0, float(gg.norm()))
        assert float((ga - gg).abs().max()) < 1e-4 * scale, (name, ga, gg)


def test_analytic_and_gpytorch_objectives_agree_to_roundoff(fitted) -> None:
    """``jittered_cholesky`` adds jitter only when a factorisation fails, so on well-posed data the
    analytic objective and GPyTorch's ``ExactMarginalLogLikelihood`` (plus the same curb) are
    the same number, and so are their gradients (closed form vs autograd)."""
    for name, theta in _theta_points(fitted).items():
        va, ga = fitted.objective.analytic(theta)
        vg, gg = fitted.objective.gpytorch(theta)
        assert abs(va - vg) < 1e-10 * max(1.0, abs(va)), (name, va - vg)
        assert float((ga - gg).abs().max()) < 1e-8 * max(1.0, float(ga.norm())), (name, ga - gg)


def test_analytic_gradient_matches_finite_differences(fitted) -> None:
    eps = 1e-4  # truncation ~1e-8 f''' against roundoff ~1e-11 / eps (K is ill-conditioned)
    for name, theta in _theta_points(fitted).items():
        _, grad = fitted.objective.analytic(theta)
        fd = torch.zeros_like(theta)
        for i in range(len(theta)):
            step = torch.zeros_like(theta)
            step[i] = eps
            hi, _ = fitted.objective.analytic(theta + step)
            lo, _ = fitted.objective.analytic(theta - step)
            fd[i] = (hi - lo) / (2 * eps)
        scale = max(1.0, float(grad.norm()))
        assert float((fd - grad).abs().max()) < 1e-6 * scale, (name, fd, grad)


# ----------------------------------------------------------------------------- trainers
def test_both_trainers_give_the_same_predictions(fitted, fitted_gpytorch, held_out) -> None:
    X, U, _ = held_out
    (ma, va), (mg, vg) = fitted.predict(X, U), fitted_gpytorch.predict(X, U)
    # means within 1 % of a predictive standard deviation, variances within 1 %
    assert (np.abs(ma - mg) < 0.01 * np.sqrt(vg)).all(), np.abs(ma - mg).max(0)
    np.testing.assert_allclose(va, vg, rtol=1e-2)
    dh = (fitted.hypers.flat() - fitted_gpytorch.hypers.flat()).abs().max()
    assert float(dh) < 0.05
    assert fitted.last_nll == pytest.approx(fitted_gpytorch.last_nll, abs=1e-4)
    assert_sane(fitted_gpytorch, X, U)


# ----------------------------------------------------------------------------- posterior
def test_cached_posterior_matches_generic_path_and_gpytorch(fitted, held_out) -> None:
    """``predict`` with one state (the decision cache of ``predict_at_state``) equals the
    generic ``M x nx`` path and GPyTorch's predictive, mean and variance incl. noise.

    Tolerances: both paths here use the cached explicit ``K⁻¹`` of ``K + 1e-9 I``; the latent
    variance ``sf² − kᵀK⁻¹k`` loses ~5 digits to cancellation when it is small against ``sf²``
    (measured ~5e-5 relative against a 40-digit mpmath reference; GPyTorch's ~1e-11), and the
    1e-9 jitter moves the mean by ~1e-5 deg.
    """
    Xs, Us, _ = held_out
    U = Us[:50]
    for x in Xs[:3]:
        mean_c, var_c = fitted.predict(x, U)
        X = np.tile(x, (len(U), 1))
        mean_g, var_g = fitted.predict(X, U)
        np.testing.assert_allclose(mean_c, mean_g, rtol=0, atol=1e-8)
        np.testing.assert_allclose(var_c, var_g, rtol=2e-4)
        mean_t, var_t = gpytorch_predict(fitted, X, U)
        np.testing.assert_allclose(mean_c, mean_t, rtol=0, atol=1e-4)
        np.testing.assert_allclose(var_c, var_t, rtol=5e-4)
        assert (var_c > fitted.noise_var.numpy() * fitted.x_scale**2).all()  # noise included
    # one output only
    m1, v1 = fitted.predict(Xs[0], U, outputs=(1,))
    m2, v2 = fitted.predict(Xs[0], U)
    np.testing.assert_array_equal(m1[:, 0], m2[:, 1])
    np.testing.assert_array_equal(v1[:, 0], v2[:, 1])


def test_prediction_follows_candidates_changed_in_place(fitted) -> None:
    """The control-factor cache must not serve stale values for an array mutated in place."""
    x = np.array([60.0, 50.0])
    U = np.linspace(0.0, 60.0, 7)[:, None]
    first, _ = fitted.predict(x, U)
    U += 60.0
    second, _ = fitted.predict(x, U)
    fresh, _ = fitted.predict(x, U.copy())
    np.testing.assert_allclose(second, fresh, rtol=0, atol=1e-12)
    assert not np.allclose(first, second)


# ----------------------------------------------------------------------------- refits and errors
def test_warm_start_from_previous_hyperparameters() -> None:
    X, U, Y = make_data(110, seed=6)
    frozen = new_model(refit_iters=0)  # no iterations: the refit keeps the start exactly
    frozen.fit(X[:100], U[:100], Y[:100])
    start = frozen.hypers.flat().clone()
    frozen.fit(X, U, Y)
    assert torch.equal(frozen.hypers.flat(), start)
    assert math.isfinite(frozen.last_nll) and frozen.num_points == 110

    model = new_model()
    model.fit(X[:100], U[:100], Y[:100])
    before, nll_before = model.hypers.flat().clone(), model.last_nll
    model.fit(X, U, Y)
    change = (model.hypers.flat() - before).abs().max()
    assert float(change) < 0.3, change  # log-hyperparameters: a few tens of percent at most
    assert math.isfinite(model.last_nll) and abs(model.last_nll - nll_before) < 0.5
    assert model.num_points == 110
    assert_sane(model, X, U)


@pytest.mark.parametrize("which", ["X", "U", "Y"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_data_raise_model_error(which: str, bad: float) -> None:
    data = dict(zip("XUY", make_data(20, seed=7), strict=True))
    data[which] = data[which].copy()
    data[which][3, 0] = bad
    with pytest.raises(ModelError, match="NaN or inf"):
        new_model().fit(data["X"], data["U"], data["Y"])


def test_misaligned_rows_raise_model_error() -> None:
    X, U, Y = make_data(20, seed=8)
    for args in [(X[:-1], U, Y), (X, U[:-1], Y), (X, U, Y[:-1])]:
        with pytest.raises(ModelError, match="aligned"):
            new_model().fit(*args)
    with pytest.raises(ModelError, match=">= 2"):
        new_model().fit(X[:1], U[:1], Y[:1])


@pytest.mark.parametrize("wrong", ["Y has 1 column", "U has 2 columns", "X has 3 columns"])
def test_misaligned_columns_raise_model_error(wrong: str) -> None:
    X, U, Y = make_data(20, seed=8)
    args = {
        "Y has 1 column": (X, U, Y[:, :1]),
        "U has 2 columns": (X, np.hstack([U, U]), Y),
        "X has 3 columns": (np.hstack([X, X[:, :1]]), U, Y),
    }[wrong]
    with pytest.raises(ModelError):
        new_model().fit(*args)


def test_unfitted_model_and_bad_ranges_raise_model_error() -> None:
    model = new_model()
    with pytest.raises(ModelError, match="not been fitted"):
        model.predict(np.array([10.0, 10.0]), np.array([[5.0]]))
    with pytest.raises(ModelError, match="not been fitted"):
        model.to_gpytorch()
    with pytest.raises(ModelError, match="high > low"):
        GPDynamicsModel(X_LOW, np.array([130.0, 0.0]), U_LOW, U_HIGH)


def test_gp_config_validation_names_the_key() -> None:
    with pytest.raises(ConfigError, match="model.noise_floor"):
        GPConfig(noise_floor=0.0)
    with pytest.raises(ConfigError, match="model.trainer"):
        GPConfig(trainer="adam")
    with pytest.raises(ConfigError, match="model.first_iters"):
        GPConfig(first_iters=0)


@pytest.mark.parametrize("jitter", [0.0, -1e-9])
def test_gp_config_rejects_non_positive_jitter(jitter: float) -> None:
    with pytest.raises(ConfigError, match="model.jitter"):
        GPConfig(jitter=jitter)


# ----------------------------------------------------------------------------- curbs
@pytest.mark.parametrize("trainer", ["analytic", "gpytorch"])
def test_noise_floor_respected_on_noise_free_data(trainer: str) -> None:
    X, U, Y = make_data(80, seed=9, noisy=False)
    model = new_model(noise_floor=1e-4, trainer=trainer)
    model.fit(X, U, Y)
    noise = model.noise_var.numpy()
    assert (noise >= 1e-4).all()
    assert (noise < 1.05e-4).all(), noise  # noise-free data: the floor is what binds
    assert_sane(model, X[:20], U[:20])


def test_lengthscales_stay_within_the_curb() -> None:
    rng = np.random.default_rng(10)
    X = rng.uniform(X_LOW, X_HIGH, (80, 2))
    U = rng.uniform(U_LOW, U_HIGH, (80, 1))
    spread = lambda m: torch.exp(m.objective.log_spread)  # noqa: E731

    # the change depends on u only: the state lengthscales want to grow without bound
    Y = X + np.column_stack([10 * np.sin(U[:, 0] / 20), 5 * np.cos(U[:, 0] / 30)])
    loose, tight = new_model(), new_model(lengthscale_curb=3.0)
    loose.fit(X, U, Y)
    tight.fit(X, U, Y)
    ratio_loose = (loose.lengthscales / spread(loose))[:, :2].numpy()
    ratio_tight = (tight.lengthscales / spread(tight))[:, :2].numpy()
    assert (ratio_loose > 10).all(), ratio_loose  # unconstrained they do grow ...
    assert (ratio_tight > 1.5).all() and (ratio_tight < 3.0 * 1.05).all(), ratio_tight  # ... curbed

    # a fast change in u wants a lengthscale well below spread / 2: the curb holds it back
    Y = X + np.column_stack([10 * np.sin(U[:, 0] / 3), 5 * np.cos(U[:, 0] / 4)])
    model = new_model(lengthscale_curb=2.0)
    model.fit(X, U, Y)
    ratio = (model.lengthscales / spread(model)).numpy()
    assert (ratio > 1 / (2.0 * 1.05)).all() and (ratio < 2.0 * 1.05).all(), ratio
    assert_sane(model, X, U)


# ----------------------------------------------------------------------------- data budget
def test_data_budget_keeps_the_newest_half_and_covers_the_rest() -> None:
    from pmoloc.models.budget import budget_subset

    rng = np.random.default_rng(0)
    old = np.repeat(rng.uniform(0, 1, (20, 3)), 30, axis=0)  # 20 set-points held 30 samples
    new = rng.uniform(0, 1, (100, 3))
    Z = np.vstack([old, new])
    keep = budget_subset(Z, 140)
    assert len(keep) == 140 and np.all(np.diff(keep) > 0)
    assert set(range(630, 700)) <= set(keep)  # the newest budget // 2
    kept_old = {tuple(row) for row in Z[keep[keep < 600]].round(12)}
    assert {tuple(row) for row in old.round(12)} <= kept_old  # every held set-point covered


def test_data_budget_bounds_the_fit_and_keeps_prediction_quality() -> None:
    X, U, Y = make_data(900, seed=3)
    Xt, Ut, Yt = make_data(300, seed=4)
    full = new_model(max_points=None)
    full.fit(X, U, Y)
    small = new_model(max_points=300)
    small.fit(X, U, Y)
    assert small.num_points == 300 and full.num_points == 900

    def rmse(m):
        return float(np.sqrt(np.mean((m.predict(Xt, Ut)[0] - Yt) ** 2)))

    assert rmse(small) < 1.3 * rmse(full)
    with pytest.raises(ConfigError, match="model.max_points"):
        GPConfig(max_points=3)


def test_streaming_budget_bounds_each_fit_and_keeps_coverage() -> None:
    """Fed a growing dataset chunk by chunk (the loop's case), each fit keeps the budget,
    the newest half, and every held set-point of the old data -- selecting only among the
    rows kept last time and those aged out since -- and starts afresh on other data."""
    rng = np.random.default_rng(1)
    held = np.repeat(rng.uniform(X_LOW, X_HIGH, (25, 2)), 40, axis=0)  # 25 holds of 40 samples
    X = np.vstack([held, rng.uniform(X_LOW, X_HIGH, (150, 2))])
    U = rng.uniform(U_LOW, U_HIGH, (len(X), 1))
    U[: len(held)] = np.repeat(rng.uniform(U_LOW, U_HIGH, (25, 1)), 40, axis=0)
    Y = true_next(X, U) + rng.normal(0.0, NOISE_SD, X.shape)
    model = new_model(max_points=200, refit_iters=0)
    for n in range(250, len(X) + 1, 150):
        model = model.spawn()
        model.fit(X[:n], U[:n], Y[:n])
        start, kept_old, _ = model.budget.archive
        assert model.num_points == 200 and start == n - 100 and len(kept_old) == 100
    Z = model.normalise_inputs(X, U)
    kept = {tuple(r) for r in Z[kept_old].round(12)}
    assert {tuple(r) for r in Z[: len(held) : 40].round(12)} <= kept  # each hold still covered
    # other data of the same length: the archive does not match, selection starts afresh
    from pmoloc.models.budget import budget_subset

    X2, U2, Y2 = make_data(len(X), seed=9)
    model.fit(X2, U2, Y2)
    Z2 = model.normalise_inputs(X2, U2)
    np.testing.assert_array_equal(model.budget.archive[1], budget_subset(Z2, 200)[:100])


def test_stable_sample_is_uniform_stable_and_value_free() -> None:
    from pmoloc.models.budget import stable_sample

    rows = np.arange(1000)
    a, b = stable_sample(rows[:970], 200), stable_sample(rows, 200)
    assert len(a) == len(b) == 200 and np.all(np.diff(b) > 0)
    assert len(np.intersect1d(a, b)) >= 180  # 30 new rows displace at most ~6 % of the sample
    np.testing.assert_array_equal(stable_sample(rows, 200), b)  # deterministic
    counts = np.histogram(b, bins=4, range=(0, 1000))[0]  # uniform over the rows
    assert counts.min() > 30, counts


def test_hyperparameter_subset_matches_the_full_fit() -> None:
    X, U, Y = make_data(600, seed=5)
    Xt, Ut, Yt = make_data(300, seed=6)
    full, sub = new_model(hyper_points=None), new_model(hyper_points=150)
    full.fit(X, U, Y)
    sub.fit(X, U, Y)
    assert sub.num_points == 600 and sub.objective.Z.shape[0] == 150
    # the noise is pinned down (the signal scale and a lengthscale trade off along a flat
    # ridge of the likelihood, by the same amount with 300 points: not compared)
    change = (sub.hypers.log_sn2 - full.hypers.log_sn2).abs().max()
    assert float(change) < 0.3, change
    (m_sub, v_sub), (m_full, v_full) = sub.predict(Xt, Ut), full.predict(Xt, Ut)
    diff = np.abs(m_sub - m_full)  # against the noise sd 0.5: the same predictions
    assert (diff.mean(0) < 0.2 * NOISE_SD).all() and (diff.max(0) < 0.6 * NOISE_SD).all(), diff
    np.testing.assert_allclose(v_sub, v_full, rtol=0.3)

    def rmse(m):
        return float(np.sqrt(np.mean((m.predict(Xt, Ut)[0] - Yt) ** 2)))

    assert rmse(sub) < 1.05 * rmse(full)
    with pytest.raises(ConfigError, match="model.hyper_points"):
        GPConfig(hyper_points=5)


def test_potri_inverse_equals_torch() -> None:
    from pmoloc.models.linalg import cholesky_inverse

    A = torch.randn(2, 80, 80, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    L = torch.linalg.cholesky(A @ A.mT + 80 * torch.eye(80))
    got, want = cholesky_inverse(L), torch.cholesky_inverse(L)
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-15)
    assert torch.equal(got, got.mT)


# ----------------------------------------------------------------------------- online updates
@pytest.fixture(scope="module")
def appended():
    """A model fitted on 200 points with 40 more appended, and the same model factorised on
    all 240 at the same hyperparameters."""
    X, U, Y = make_data(240, seed=8)
    U = np.round(U)  # commands at the valve's resolution, as in the loop
    model = new_model(max_points=None)
    model.fit(X[:200], U[:200], Y[:200])
    grid = np.linspace(0.0, 120.0, 121)[:, None]
    model.prepare_candidates(grid, outputs=(0,))
    for k in range(200, 240):
        assert model.append(X[k], U[k], Y[k])
    ref = new_model(max_points=None, refit_iters=0)
    ref.hypers = model.hypers
    ref.fit(X, U, Y)
    assert torch.equal(ref.hypers.flat(), model.hypers.flat())
    return model, ref, X, grid


def prediction_rounding(ref, Xs: np.ndarray, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How far two backward-stable factorisations of the same posterior may put its mean and
    variance apart (physical units, ``M x E``), first order: each route is exact for
    ``K + ΔK``, ``‖ΔK‖ ≤ γ_{3N+1} ‖|L||Lᵀ|‖_F`` (Higham, Thm 10.4), which moves ``k*ᵀα``
    by ``‖k*‖ κ(K) ‖ΔK‖/‖K‖ ‖α‖`` and ``k*ᵀK⁻¹k*`` by ``‖K⁻¹k*‖² ‖ΔK‖``; twice for two routes,
    plus a few roundings of the sums' sizes."""
    u = np.finfo(float).eps / 2
    Z = torch.as_tensor(ref.normalise_inputs(Xs, grid))
    dm, dv = np.empty((len(Z), ref.E)), np.empty((len(Z), ref.E))
    for e in range(ref.E):
        L = ref.chol[e].numpy()
        N = len(L)
        K = L @ L.T
        dK = 3 * N * u / (1 - 3 * N * u) * np.linalg.norm(np.abs(L) @ np.abs(L.T), "fro")
        ks = ref.kernel(Z, e).numpy()  # M x N
        alpha = ref.alpha[e].numpy()
        a = np.linalg.solve(K, ks.T)  # N x M: K⁻¹k*
        rel_alpha = np.linalg.cond(K) * dK / np.linalg.norm(K, 2)
        sf2 = float(ref.signal_var[e])
        dm[:, e] = 2 * rel_alpha * np.linalg.norm(ks, axis=1) * np.linalg.norm(alpha)
        dm[:, e] += 4 * N * u * (np.abs(ks) @ np.abs(alpha))
        dv[:, e] = 2 * dK * (a * a).sum(0) + 4 * N * u * (sf2 + (ks * a.T).sum(1))
    scale = ref.x_scale
    return dm * scale + 4 * u * np.abs(Xs[:, : ref.E]), dv * scale**2


def test_appended_points_equal_a_full_factorisation(appended) -> None:
    model, ref, X, grid = appended
    assert model.num_points == 240 and model.block is not None
    for x in (X[230], X[10], np.array([65.0, 40.0])):
        Xs = np.tile(x, (len(grid), 1))
        dm, dv = prediction_rounding(ref, Xs, grid)
        for outputs in ((0,), (0, 1)):  # the grid's basis (output 0 prepared, 1 on first use)
            (m1, v1), (m2, v2) = model.predict(x, grid, outputs), ref.predict(x, grid, outputs)
            assert np.all(np.abs(m1 - m2) <= dm[:, outputs]), outputs
            assert np.all(np.abs(v1 - v2) <= dv[:, outputs]), outputs
        (m1, v1), (m2, v2) = model.predict(Xs, grid), ref.predict(Xs, grid)
        assert np.all(np.abs(m1 - m2) <= dm) and np.all(np.abs(v1 - v2) <= dv)


def test_appended_block_folds_into_the_factor(appended) -> None:
    """The folded factor and weights equal a full factorisation's to rounding: each route is
    exact for ``K + ΔK`` with ``|ΔK| ≤ γ_{3N+1} |L||Lᵀ|`` (Higham, Thm 10.4), which moves
    ``L`` by at most ``κ(K) ‖ΔK‖_F/‖K‖ ‖L‖`` (Thm 10.8) and ``α = K⁻¹y`` by
    ``κ(K) ‖ΔK‖/‖K‖ ‖α‖`` (first order, Thm 7.2); the two routes differ by twice that."""
    model, ref, _, _ = appended
    torch.testing.assert_close(model.train_inputs, ref.train_inputs, rtol=0, atol=0)
    u = np.finfo(float).eps / 2
    for e in range(model.E):
        L = ref.chol[e].numpy()
        N = len(L)
        K = L @ L.T
        rel = 3 * N * u / (1 - 3 * N * u) * np.linalg.norm(np.abs(L) @ np.abs(L.T), "fro")
        rel *= np.linalg.cond(K) / np.linalg.norm(K, 2)
        dL = np.linalg.norm(model.chol[e].numpy() - L, "fro")
        assert dL <= 2 * rel * np.linalg.norm(L, 2), (e, dL)
        da = np.linalg.norm(model.alpha[e].numpy() - ref.alpha[e].numpy())
        assert da <= 2 * rel * np.linalg.norm(ref.alpha[e].numpy()), (e, da)
    assert model.block is None and model.num_points == 240


def test_append_refuses_non_finite_and_unfitted() -> None:
    X, U, Y = make_data(60, seed=2)
    model = new_model()
    with pytest.raises(ModelError, match="not been fitted"):
        model.append(X[0], U[0], Y[0])
    model.fit(X[:50], U[:50], Y[:50])
    assert not model.append(X[50], U[50], np.array([np.nan, 1.0]))
    assert model.num_points == 50 and model.block is None
