"""Tests of receding-horizon PMOLOC (``pmoloc.controllers.mpc``).

* ``H = 1`` is PMOLOC, decision for decision, on a seeded closed-loop run of the simulator;
* moment-matched ``H``-step predictions against Monte-Carlo rollouts of the same GP (the
  particles propagation with many particles): exact at one uncertain step, close over five;
* the sequence search: bounds, the move-rate bound, the warm start, determinism;
* configuration errors name their key.
"""

from __future__ import annotations

import mpmath
import numpy as np
import pytest
from test_configs import build
from test_pmoloc import BOUNDS, plant_next

from pmoloc.controllers.costs import saturating_rank
from pmoloc.controllers.mpc import MpcConfig, PmolocMpcController
from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController
from pmoloc.errors import ConfigError
from pmoloc.loop import run_closed_loop
from pmoloc.types import ANGLE


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    n = 200
    X = np.column_stack([rng.uniform(0, 130, n), rng.uniform(0, 120, n)])
    U = rng.uniform(0, 120, (n, 1))
    Y = plant_next(X, U) + rng.normal(0.0, [1.0, 1.0], (n, 2))
    return X, U, Y


def mpc(data, **changes) -> PmolocMpcController:
    controller = PmolocMpcController(MpcConfig(**{**BOUNDS, **changes}))
    controller.learn(*data)
    return controller


def _run(overrides):
    e = build(["reference.num_steps=4", *overrides])
    result = run_closed_loop(e.plant, e.controller, e.segments, e.loop)
    assert result.status == "FINISHED", result.reason
    return result.timeseries.as_arrays()


def test_horizon_one_is_pmoloc_decision_for_decision():
    """The same seeded run with PMOLOC and with the MPC at H = 1: every command, optimal
    action and virtual action equal, bit for bit (the search is then PMOLOC's evaluation)."""
    a = _run(["controller=pmoloc"])
    for search in ("cem", "shooting"):
        b = _run(["controller=pmoloc_mpc", "controller.horizon=1", f"controller.search={search}"])
        for key in ("u", "u_opt", "v", "angle"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def _particles_moments(data, x, U, particles):
    c = mpc(data, horizon=U.shape[1], propagation="particles", particles=particles)
    steps = list(c.predict_trajectory(x, U, (0, 1)))
    # the angle's mean and variance per step: mean of means; mean variance + variance of means
    return [(mu.mean(), s2.mean() + mu.var()) for mu, s2 in steps]


def test_moment_matching_against_monte_carlo_rollouts(data):
    """Five steps of a fixed sequence: the moment-matched mean and variance of the angle
    against 20 000 rollouts of the same GP (each step sampled from its predictive at the
    particle). Step 1 from a known state is exact in both; afterwards moment matching is the
    Gaussian approximation, here within 3 % of the Monte-Carlo variance and a small fraction
    of the standard deviation in the mean."""
    x = np.array([40.0, 50.0])
    U = np.array([[80.0, 80.0, 30.0, 30.0, 100.0]])
    c = mpc(data, horizon=5, propagation="mm")
    mm = [(float(m[0]), float(v[0])) for m, v in c.predict_trajectory(x, U, (0, 1))]
    mc = _particles_moments(data, x, U, 20000)
    for h, ((m1, v1), (m2, v2)) in enumerate(zip(mm, mc, strict=True)):
        se = np.sqrt(v2 / 20000)
        assert abs(m1 - m2) < 4 * se + 0.02 * np.sqrt(v2), (h, m1, m2, v2)
        assert abs(v1 - v2) < 0.03 * v2 + 1e-9, (h, v1, v2)
    assert mm[-1][1] > 2 * mm[0][1]  # the uncertainty does accumulate over the horizon


def test_input_uncertainty_first_step_is_exact(data):
    """One step at an uncertain input: moment matching gives the exact mean and variance of
    the GP's prediction (checked against 200 000 draws of the input), and a vanishing input
    noise gives the prediction at the known state."""
    x, u = np.array([60.0, 40.0]), np.array([[70.0]])
    c = mpc(
        data, horizon=1, input_uncertainty=True, input_noise_angle=9.0, input_noise_pressure=16.0
    )
    ((m, v),) = c.predict_trajectory(x, u, (0, 1))
    rng = np.random.default_rng(1)
    xs = x + rng.normal(0.0, [3.0, 4.0], (200000, 2))
    mean, var = c.model.predict(xs, np.full((len(xs), 1), 70.0))
    mu, s2 = mean[:, ANGLE], var[:, ANGLE]
    se = mu.std() / np.sqrt(len(mu))
    assert abs(m[0] - mu.mean()) < 4 * se
    assert v[0] == pytest.approx(s2.mean() + mu.var(), rel=0.01)
    tiny = mpc(
        data, horizon=1, input_uncertainty=True, input_noise_angle=1e-12, input_noise_pressure=1e-12
    )
    ((m0, v0),) = tiny.predict_trajectory(x, u, (0, 1))
    mean, var = tiny.model.predict(x, u)
    tol_mean, tol_var = _moment_matching_rounding(tiny.model, x, u)
    assert abs(m0[0] - mean[0, ANGLE]) <= tol_mean
    assert abs(v0[0] - var[0, ANGLE]) <= tol_var


def _moment_matching_rounding(model, x: np.ndarray, u: np.ndarray) -> tuple[float, float]:
    """Rounding bounds (deg, deg²) of the moment-matched angle at a known input, from the
    terms its formulas sum (``pilco_mm.se_moments_batch``), for any summation order.

    At ``S → 0``, ``Q_ij = k_i k_j`` and ``M = Σ_i β_i k_i``, ``V = σf² + Σ_ij W_ij Q_ij − M²``
    with ``W = ββᵀ − K⁻¹``: ``K⁻¹``'s entries (~1/σn², alternating in sign) make
    ``Σ|W_ij Q_ij|`` ~1e7 times ``V`` here, so that sum's rounding, not the GP, sets the
    agreement (the Cholesky-based prediction it is compared with is accurate to ~1e-16).
    Each term's relative error: its exponent's absolute error, a ``(D+2)``-term inner product
    of size ``|ln Q_ij|``; the sum of ``n = N²`` terms adds ``√n·u·Σ|t|`` (Higham & Mary's
    probabilistic bound, λ = 1), so the bound holds for any BLAS kernel's blocking.
    """
    import torch

    u_ = np.finfo(float).eps / 2
    z = torch.as_tensor(model.normalise_inputs(x[None], u))
    k = model.kernel(z, ANGLE).numpy()[0]
    beta, K_inv = model.alpha[ANGLE].numpy(), model.K_inv[ANGLE].numpy()
    N, D = len(k), z.shape[1]
    ln_k = np.abs(np.log(k))
    terms = np.abs((np.outer(beta, beta) - K_inv) * np.outer(k, k))
    per_term = (D + 2) * (1.0 + ln_k[:, None] + ln_k[None, :])
    M = float(beta @ k)
    var = u_ * ((terms * (per_term + N)).sum() + 4 * (M**2 + float(model.signal_var[ANGLE])))
    bk = np.abs(beta * k)
    mean = u_ * (bk * ((D + 2) * (1.0 + ln_k) + np.sqrt(N))).sum()
    scale = model.x_scale[ANGLE]
    return mean * scale + 2 * u_ * abs(x[ANGLE]), var * scale**2


@pytest.mark.parametrize("search", ["cem", "mppi", "shooting"])
def test_search_respects_bounds_and_warm_starts(data, search):
    c = mpc(
        data,
        horizon=6,
        search=search,
        propagation="mean",
        move_rate=5.0,
        samples=16,
        iterations=2,
        num_candidates=30,
    )
    x = np.array([20.0, 10.0])
    c.begin_iteration(np.full(30, 90.0))
    assert c.plan is None  # no decision yet
    d1 = c.act(x, 90.0)
    plan = c.plan
    assert plan.shape == (6,)
    assert np.all((plan >= 0.0) & (plan <= 120.0))
    assert np.all(np.abs(np.diff(plan)) <= 5.0 + 1e-9)
    assert d1.u_opt == plan[0]
    # the next decision evaluates the shifted plan: its cost is never worse than the shift's
    shifted = np.append(plan[1:], plan[-1])[None]
    y = np.array([25.0, 15.0])
    targets = c.targets(90.0)
    J_shift, viol = c.evaluate(y, shifted, targets)
    assert viol[0] == 0.0
    c.act(y, 90.0)
    J_best, _ = c.evaluate(y, c.plan[None], targets)
    assert J_best[0] <= J_shift[0] + 1e-12


def test_search_is_deterministic(data):
    x = np.array([50.0, 30.0])
    plans = []
    for _ in range(2):
        c = mpc(data, horizon=4, propagation="particles", particles=8, samples=16, iterations=2)
        c.act(x, 70.0)
        plans.append(c.plan)
    np.testing.assert_array_equal(*plans)


def test_preview_uses_the_future_reference(data):
    c = mpc(data, horizon=4, propagation="mean")
    ref = np.array([10.0, 10.0, 20.0, 30.0, 40.0])
    c.begin_iteration(ref)
    np.testing.assert_array_equal(c.targets(10.0), [10.0, 10.0, 20.0, 30.0])
    for r in ref[:3]:  # three decisions: three steps into the reference
        c.act(np.array([r, 40.0]), r)
    np.testing.assert_array_equal(c.targets(30.0), [30.0, 40.0, 40.0, 40.0])
    assert np.all(c.targets(55.0) == 55.0)  # not the reference's value: the target held
    flat = mpc(data, horizon=4, propagation="mean", preview=False)
    flat.begin_iteration(ref)
    assert np.all(flat.targets(10.0) == 10.0)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("horizon", 0),
        ("horizon", 51),
        ("samples", 1),
        ("elites", 100),
        ("search", "bfgs"),
        ("propagation", "ukf"),
        ("init_std", 0.0),
        ("move_rate", -1.0),
        ("move_rate", "fast"),
        ("move_penalty", -0.1),
        ("input_noise_angle", 0.0),
        ("particles", 0),
        ("inducing", 1),
        ("inducing", 2.5),
    ],
)
def test_bad_options_name_their_key(key, value):
    with pytest.raises(ConfigError) as err:
        MpcConfig(**{**BOUNDS, key: value})
    assert err.value.key == f"controller.{key}"


def test_closed_loop_on_the_simulator_tracks():
    """H = 3 with moment matching on simulated A: finishes and tracks (seeded)."""
    a = _run(
        [
            "controller=pmoloc_mpc",
            "controller.horizon=3",
            "controller.samples=16",
            "controller.iterations=2",
            "controller.propagation=mm",
        ]
    )
    last = a["iteration"] == a["iteration"].max()
    err = np.sqrt(np.mean((a["angle"][last] - a["reference"][last]) ** 2))
    assert err < 6.0, err


def test_closed_loop_with_sparse_moment_matching():
    """The same run through FITC moment matching (``controller.inducing``): finishes, tracks,
    and did use the inducing inputs (the data outnumber them)."""
    e = build(
        [
            "reference.num_steps=4",
            "controller=pmoloc_mpc",
            "controller.horizon=3",
            "controller.samples=16",
            "controller.iterations=2",
            "controller.propagation=mm",
            "controller.inducing=8",
        ]
    )
    result = run_closed_loop(e.plant, e.controller, e.segments, e.loop)
    assert result.status == "FINISHED", result.reason
    Z = e.controller.inducing_inputs
    assert Z is not None and Z.shape == (8, 3)
    a = result.timeseries.as_arrays()
    last = a["iteration"] == a["iteration"].max()
    err = np.sqrt(np.mean((a["angle"][last] - a["reference"][last]) ** 2))
    assert err < 6.0, err


# ---------------------------------------------------------------- ranking without saturated ties
FAR = (np.array([0.0, 0.0]), 130.0)  # one step reaches ≤ 26° (toy plant): > 100° from 130°


def test_horizon_one_ranks_as_pmoloc_where_every_cost_saturates(data):
    """At σc = 0.01 every candidate's E[C] from ``FAR`` rounds to exactly 1.0 (the premise,
    checked), so an argmin over E[C] returns the first feasible candidate; the MPC at H = 1
    must choose PMOLOC's candidate, which ranks by ``−log(1 − E[C])``."""
    x, r = FAR
    pm = PmolocController(PmolocConfig(**BOUNDS, sigma_c=0.01))
    pm.learn(*data)
    c = mpc(data, horizon=1, sigma_c=0.01)
    U = c.candidates()
    mean, var = c.model.predict(x, U[:, None], outputs=(ANGLE,))
    cost, violation = c.predicted_costs(mean[:, 0], var[:, 0], r)
    assert np.all(cost == 1.0)
    u_pm, _ = pm.optimal_action(x, r)
    u_mpc, J = c.optimal_action(x, r)
    assert u_mpc == u_pm
    assert J == 1.0
    assert u_mpc != U[np.flatnonzero(violation == 0.0)[0]]  # not the first of the ties


def _exact_J(c, x, U, targets) -> list:
    """``J − H = −Σ_h e^(−q_h)`` of each sequence in 50-digit arithmetic (``q_h``: the
    saturating rank of each step's predicted angle, float64, relative error ~1e-16): ``J``
    less the constant ``H``, as ``1 − e^(−800)`` would round to 1 at 50 digits too."""
    cfg, span = c.config, c.config.x_max - c.config.x_min
    J = [mpmath.mpf(0)] * len(U)
    with mpmath.workdps(50):
        for h, (mu, s2) in enumerate(c.predict_trajectory(x, U, (0, 1))):
            q = saturating_rank(
                (mu - cfg.x_min) / span, s2 / span**2, (targets[h] - cfg.x_min) / span, cfg.sigma_c
            )
            J = [j - mpmath.exp(-mpmath.mpf(float(v))) for j, v in zip(J, q, strict=True)]
    return J


def test_saturated_sequences_are_ranked_by_their_distance(data):
    """H = 3, σc = 0.01, shooting over the held candidates from ``FAR``: every step's E[C]
    of every held sequence rounds to 1.0 (checked: all J equal 3.0 in float64), yet the
    chosen sequence is the best held one in 50-digit arithmetic, not the first (the polish
    keeps it: pushing hardest towards the far target at every step)."""
    x, r = FAR
    c = mpc(data, horizon=3, search="shooting", sigma_c=0.01, num_candidates=13, elites=3)
    held = np.repeat(c.candidates()[:, None], 3, axis=1)
    targets = c.targets(r)
    J, viol = c.evaluate(x, held, targets)
    feasible = viol == 0.0
    assert np.all(J[feasible] == 3.0)
    exact = _exact_J(c, x, held, targets)
    ok = [int(i) for i in np.flatnonzero(feasible)]
    best = min(ok, key=lambda i: exact[i])
    assert best != ok[0]
    c.optimal_action(x, r)
    np.testing.assert_array_equal(c.plan, held[best])


def test_rank_with_a_move_penalty_orders_as_the_exact_cost(data):
    """With a move penalty the rank is ``P − S``. Held sequences towards a target 75° away
    at σc = 0.01 with ``ρ = 1e-17``: ``P`` (≤ 1e-17) and most sequences' ``S`` are below half
    an ulp of ``J ≈ 3``, so float64 ``J`` ties them (checked) and its order is not the exact
    one, yet the rank's order is that of ``J = P + Σ E[C]`` in 50-digit arithmetic (``P``:
    the first move from the first sequence's command, 64 kPa: no two equal P; the rest
    held)."""
    x, r = FAR[0], 75.0
    c = mpc(data, horizon=3, sigma_c=0.01, num_candidates=13, move_penalty=1e-17)
    held = np.repeat(np.append(64.0, c.candidates())[:, None], 3, axis=1)  # moves from 64
    targets = c.targets(r)
    J, rank, viol = c.evaluate_ranked(x, held, targets)
    ok = [int(i) for i in np.flatnonzero(viol == 0.0)]
    with mpmath.workdps(50):
        P = [mpmath.mpf(1e-17) * (mpmath.mpf(u) - 64) ** 2 / 120**2 for u in held[:, 0]]
        exact = [e + p for e, p in zip(_exact_J(c, x, held, targets), P, strict=True)]
        order = sorted(ok, key=lambda i: exact[i])
    assert len(np.unique(J[ok])) < len(ok)  # float64 J: ties
    assert sorted(ok, key=lambda i: J[i]) != order  # which do not order as the exact J
    assert sorted(ok, key=lambda i: rank[i]) == order


# ---------------------------------------------------------------- the mean trajectory's GP step
def _direct_prediction_bounds(model, m1: np.ndarray, u: np.ndarray):
    """The float64 GP prediction of the angle at states ``m1`` (``B x 2``) under ``u``
    (``B``), through ``model.predict``, and rounding bounds (deg, deg²) for any other
    backward-stable evaluation of the same formulas.

    ``μ = (L⁻¹k)ᵀ(L⁻¹y)`` and ``σ² = σf² − ‖L⁻¹k‖² + σn²``: a triangular solve (or a
    product with a computed ``L⁻¹``) has a relative error of at most ``N·κ(L)·u`` (Higham,
    Thm 8.5/8.7; ``κ(L) = √κ(K)``), the inner products add ``N·u``; per term of size
    ``‖L⁻¹k‖·‖L⁻¹y‖`` (mean) and ``‖L⁻¹k‖²`` (variance), doubled for the two evaluations
    compared, plus the rounding of ``σf²`` and of the physical units' ``x + Δ``."""
    import torch
    from scipy.linalg import solve_triangular

    u_ = np.finfo(float).eps / 2
    mean, var = model.predict(m1, u[:, None])
    L = model.chol[ANGLE].numpy()
    N = len(L)
    kappa = np.linalg.cond(L)
    z = torch.as_tensor(model.normalise_inputs(m1, u[:, None]))
    V = solve_triangular(L, model.kernel(z, ANGLE).numpy().T, lower=True)  # N x B
    w = L.T @ model.alpha[ANGLE].numpy()  # L⁻¹y, y = K α = L Lᵀ α
    rel = 2 * (2 * N * kappa + N) * u_
    scale = model.x_scale[ANGLE]
    tol_mean = rel * np.linalg.norm(V, axis=0) * np.linalg.norm(w) * scale
    tol_mean += 4 * u_ * (np.abs(m1[:, ANGLE]) + np.abs(mean[:, ANGLE]))
    sf2 = float(model.signal_var[ANGLE]) + float(model.noise_var[ANGLE])
    tol_var = (rel * (V * V).sum(0) + 4 * u_ * sf2) * scale**2
    return mean[:, ANGLE], var[:, ANGLE], tol_mean, tol_var


def _mean_trajectory_against_direct(c, x, U):
    """Step 2 of the mean trajectory against ``model.predict`` at the same inputs (step 1's
    mean state: ``model.predict`` itself, in both)."""
    _, (mu2, s22) = list(c.predict_trajectory(x, U, (0, 1)))
    m1, _ = c.model.predict(x, U[:, :1])
    mean, var, tol_mean, tol_var = _direct_prediction_bounds(c.model, m1, U[:, 1])
    assert np.all(np.abs(mu2 - mean) <= tol_mean), (np.abs(mu2 - mean) / tol_mean).max()
    assert np.all(np.abs(s22 - var) <= tol_var), (np.abs(s22 - var) / tol_var).max()
    assert tol_mean.max() < 1e-6 and tol_var.max() < 1e-6  # the bounds say something


def test_mean_step_agrees_with_the_gp_prediction(data):
    """The mean trajectory's step (numpy kernel, cached ``L⁻¹``) against ``model.predict``
    (torch kernel, triangular solves) within the rounding bounds of the two evaluations."""
    rng = np.random.default_rng(5)
    U = rng.uniform(0.0, 120.0, (40, 2))
    c = mpc(data, horizon=2, propagation="mean")
    _mean_trajectory_against_direct(c, np.array([40.0, 50.0]), U)


def test_mean_step_follows_online_appended_points(data):
    """Points appended online after a decision: the cached ``L⁻¹`` is extended by their rows,
    and the step still agrees with the GP's prediction on all points."""
    rng = np.random.default_rng(6)
    U = rng.uniform(0.0, 120.0, (40, 2))
    x = np.array([70.0, 20.0])
    c = mpc(data, horizon=2, propagation="mean")
    list(c.predict_trajectory(x, U, (0, 1)))  # the cache, at N points
    n = c.model.num_points
    m1, _ = c.model.predict(x, U[:3, :1])
    for xa, ua in zip(m1, U[:3, 1:], strict=True):  # at step 2's inputs: they count there
        assert c.model.append(xa, ua, plant_next(xa[None], ua[None])[0])
    assert c.model.num_points == n + 3
    _mean_trajectory_against_direct(c, x, U)
