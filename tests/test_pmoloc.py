"""Tests of the PMOLOC controller (``pmoloc.controllers.pmoloc``, docs/method.md).

The GP is fitted on seeded random transitions of a simple known plant,
``angle' = 0.8 angle + 0.2 f(u)`` with ``f`` monotone (no simulator needed); the optimiser is
checked against a brute-force search with ``model.predict`` and the cost functions, and the
cost selection against a stub model whose predictive distribution is set by hand.
"""

from __future__ import annotations

import numpy as np
import pytest

from pmoloc import seeding
from pmoloc.controllers.costs import expected_quadratic_cost, expected_saturating_cost
from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController
from pmoloc.errors import ConfigError
from pmoloc.types import ANGLE, Controller

BOUNDS = dict(u_min=0.0, u_max=120.0, x_min=0.0, x_max=130.0)  # kPa, deg (Table I)


def static(u: np.ndarray) -> np.ndarray:
    """Monotone static angle of the toy plant, deg (0 at 0 kPa, 130 at 120 kPa)."""
    return 130.0 * (np.asarray(u, float) / 120.0) ** 1.5


def plant_next(X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """``N x nx`` states, ``N x nu`` commands -> ``N x nx`` next states of the toy plant."""
    return np.column_stack([0.8 * X[:, 0] + 0.2 * static(U[:, 0]), 0.3 * X[:, 1] + 0.7 * U[:, 0]])


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    n = 120  # Table I: N = 120 initial samples
    X = np.column_stack([rng.uniform(0, 130, n), rng.uniform(0, 120, n)])
    U = rng.uniform(0, 120, (n, 1))
    Y = plant_next(X, U) + rng.normal(0.0, [0.3, 0.3], (n, 2))
    return X, U, Y


def make_controller(data, **changes) -> PmolocController:
    controller = PmolocController(PmolocConfig(**{**BOUNDS, **changes}))
    controller.learn(*data)
    return controller


@pytest.fixture(scope="module")
def fitted(data) -> PmolocController:
    return make_controller(data)


def brute_force(controller: PmolocController, x: np.ndarray, r: float, U: np.ndarray):
    """Expected cost and predicted angle of every candidate, through the generic
    ``M x nx`` prediction path and the cost functions; and the index the controller must pick."""
    c = controller.config
    X = np.tile(x, (len(U), 1))
    mean, var = controller.model.predict(X, U[:, None])
    mu, s2 = mean[:, ANGLE], var[:, ANGLE]
    span = c.x_max - c.x_min
    fn = {"saturating": expected_saturating_cost, "quadratic": expected_quadratic_cost}[c.cost]
    cost = fn((mu - c.x_min) / span, s2 / span**2, (r - c.x_min) / span, c.sigma_c)
    violation = np.maximum(c.x_min - mu, 0) + np.maximum(mu - c.x_max, 0)
    if (violation > 0).all():
        best = int(np.argmin(violation))
    else:
        best = int(np.argmin(np.where(violation > 0, np.inf, cost)))
    return cost, mu, best


GRID = np.linspace(0.0, 120.0, 120)  # M = 120 evenly spaced pressures over [u_min, u_max]


# ----------------------------------------------------------------------------- configuration
@pytest.mark.parametrize(
    "changes, key",
    [
        (dict(sigma_c=0.0), "controller.sigma_c"),
        (dict(sigma_c=-0.1), "controller.sigma_c"),
        (dict(sigma_c=float("nan")), "controller.sigma_c"),
        (dict(num_candidates=0), "controller.num_candidates"),
        (dict(num_candidates=-5), "controller.num_candidates"),
        (dict(num_candidates=2.5), "controller.num_candidates"),
        (dict(u_min=120.0), "actuator.u_min"),
        (dict(u_min=150.0), "actuator.u_min"),
        (dict(x_min=130.0), "actuator.x_min"),
        (dict(candidates="sobol"), "controller.candidates"),
        (dict(cost="absolute"), "controller.cost"),
        (dict(error_gain=-0.1), "controller.error_gain"),
    ],
)
def test_config_validation_names_the_key(changes: dict, key: str) -> None:
    with pytest.raises(ConfigError) as info:
        PmolocConfig(**{**BOUNDS, **changes})
    assert info.value.key == key
    assert key in str(info.value)
    bad = next(iter(changes.values()))
    if isinstance(bad, str):
        assert repr(bad) in str(info.value)  # says what was found


def test_defaults_are_table_one_and_satisfy_the_protocol(fitted) -> None:
    c = PmolocConfig(**BOUNDS)
    assert (c.sigma_c, c.error_gain, c.num_candidates) == (0.1, 0.1, 120)
    assert (c.candidates, c.cost, c.resolution) == ("grid", "saturating", 1.0)
    assert isinstance(fitted, Controller)
    np.testing.assert_array_equal(fitted.candidates(), GRID)


# ----------------------------------------------------------------------------- optimal action
@pytest.mark.parametrize(
    "x, r",
    [
        ([50.0, 40.0], 55.0),  # reachable next angles from here: [40, 66] deg
        ([100.0, 80.0], 90.0),  # [80, 106]
        ([10.0, 5.0], 20.0),  # [8, 34]
        ([60.0, 60.0], 120.0),  # out of reach: the most the actuator can do
    ],
)
def test_u_opt_minimises_expected_cost_over_the_grid(fitted, x, r: float) -> None:
    x = np.array(x)
    u_opt, cost_opt = fitted.optimal_action(x, r)
    cost, mu, best = brute_force(fitted, x, r, GRID)
    assert u_opt in GRID
    # the brute-force minimum; the controller's cached path and the generic one differ by
    # <~1e-8 in cost (variance round-off, tests/test_gp.py), neighbours on the grid by ~1e-4
    assert cost_opt <= cost.min() + 1e-7
    assert cost_opt == pytest.approx(cost[best], abs=1e-7)
    assert u_opt == GRID[best]
    # and it does the job on the true plant
    reachable = 0.8 * x[0] + 0.2 * static(120.0)
    true_next = plant_next(x[None, :], np.array([[u_opt]]))[0, ANGLE]
    if r <= reachable:
        assert abs(true_next - r) < 2.0, (true_next, r)
    else:
        assert u_opt > 115.0


def test_state_bounds_keep_the_predicted_angle_below_x_max(data, fitted) -> None:
    x, r = np.array([50.0, 40.0]), 64.0  # the unconstrained choice predicts ~64 deg
    u_free, _ = fitted.optimal_action(x, r)
    _, mu_free, _ = brute_force(fitted, x, r, GRID)
    assert mu_free[GRID == u_free][0] > 60.0  # so the bound below is active

    bounded = make_controller(data, x_max=60.0)
    u_opt, cost_opt = bounded.optimal_action(x, r)
    cost, mu, best = brute_force(bounded, x, r, GRID)
    assert mu[GRID == u_opt][0] <= 60.0
    assert u_opt == GRID[best] and cost_opt == pytest.approx(cost[best], abs=1e-7)
    assert mu[GRID == u_opt][0] > 59.0  # the best feasible candidate is at the bound
    assert u_opt < u_free


@pytest.mark.parametrize(
    "bounds, expected",
    [
        (dict(x_max=30.0), "lowest"),  # every candidate predicts >= 40 deg > x_max
        (dict(x_min=90.0), "highest"),  # every candidate predicts <= 66 deg < x_min
    ],
)
def test_no_feasible_candidate_takes_the_least_violating(data, bounds, expected) -> None:
    controller = make_controller(data, **bounds)
    x, r = np.array([50.0, 40.0]), 64.0
    u_opt, _ = controller.optimal_action(x, r)
    _, mu, best = brute_force(controller, x, r, GRID)
    c = controller.config
    assert ((mu > c.x_max) | (mu < c.x_min)).all()
    assert u_opt == GRID[best]
    pick = np.argmin(mu) if expected == "lowest" else np.argmax(mu)
    assert mu[GRID == u_opt][0] == pytest.approx(mu[pick])
    assert (u_opt < 5.0) if expected == "lowest" else (u_opt > 115.0)


# ----------------------------------------------------------------------------- virtual action
def test_virtual_action_accumulates_normalised_error(data) -> None:
    lam = 0.1
    controller = make_controller(data, error_gain=lam)
    r, angles = 60.0, [20.0, 35.0, 50.0, 58.0, 61.0, 63.0]
    total = 0.0
    for k, angle in enumerate(angles):
        x = np.array([angle, 0.5 * angle])
        d = controller.act(x, r)
        total += lam * (r - angle) / 130.0  # normalised angle error, λ-weighted
        assert controller.v == pytest.approx(total, abs=1e-12), k
        # the applied command: u_opt plus the reported virtual action (kPa), clipped, 1 kPa
        assert d.u == float(np.clip(np.round(d.u_opt + d.v), 0.0, 120.0))
        assert d.u == int(d.u) and 0.0 <= d.u <= 120.0
        assert abs(d.v) <= 120.0 * controller.config.virtual_limit
        assert d.u_opt in GRID and np.isfinite(d.expected_cost)
    # v is kept across iterations: neither learning nor a new reference resets it
    before = controller.v
    controller.learn(*data)
    controller.begin_iteration(np.full(30, 80.0))
    assert controller.v == before


def test_virtual_action_saturates_and_command_is_clipped(fitted) -> None:
    c = PmolocController(PmolocConfig(**BOUNDS, error_gain=0.5, virtual_limit=1.0))
    c.model = fitted.model  # same fitted GP, fresh virtual action
    vs, us = [], []
    for _ in range(4):  # r − θ = 130 deg: +0.5 per step -> 0.5, 1, 1, 1
        d = c.act(np.array([0.0, 0.0]), 130.0)
        vs.append(c.v)
        us.append(d.u)
    assert vs == pytest.approx([0.5, 1.0, 1.0, 1.0])
    assert us[1:] == [120.0] * 3  # u_opt + 120 kPa of virtual action: clipped to u_max
    for _ in range(5):  # r − θ = −130 deg: back down and into the lower limit
        d = c.act(np.array([130.0, 120.0]), 0.0)
        vs.append(c.v)
        us.append(d.u)
    assert vs[4:] == pytest.approx([0.5, 0.0, -0.5, -1.0, -1.0])
    assert us[-1] == 0.0  # clipped to u_min
    assert all(0.0 <= u <= 120.0 for u in us)

    tight = PmolocController(PmolocConfig(**BOUNDS, error_gain=0.5, virtual_limit=0.25))
    tight.model = fitted.model
    applied = []
    for _ in range(3):
        applied.append(tight.act(np.array([0.0, 0.0]), 130.0).v)
        assert tight.v == pytest.approx(0.25)
    assert applied == pytest.approx([0.0, 30.0, 30.0])  # v_t in kPa: 0.25 x 120 kPa


@pytest.mark.parametrize("resolution", [0.0, 1.0, 5.0])
def test_command_rounded_to_the_valve_resolution(fitted, resolution: float) -> None:
    c = PmolocController(PmolocConfig(**BOUNDS, error_gain=0.013, resolution=resolution))
    c.model = fitted.model
    for angle in [12.3, 47.9, 88.1]:
        d = c.act(np.array([angle, 30.0]), 71.7)
        raw = float(np.clip(d.u_opt + d.v, 0.0, 120.0))
        if resolution == 0.0:
            assert d.u == pytest.approx(raw, abs=1e-12)
        else:
            assert d.u == pytest.approx(round(raw / resolution) * resolution, abs=1e-9)
            assert abs(d.u - raw) <= resolution / 2 + 1e-9


def test_applied_virtual_action_is_v_t_with_v_0_zero(fitted) -> None:
    """docs/method.md: ``u_t = clip(u_opt + v_t)`` and ``v_{t+1} = v_t + λ (r − x_t)``, ``v_0 = 0``:
    the error measured at ``t`` first acts at ``t + 1``."""
    c = PmolocController(PmolocConfig(**BOUNDS, error_gain=0.1))
    c.model = fitted.model
    angles, r = [20.0, 30.0, 45.0], 60.0
    applied, v = [], 0.0
    for angle in angles:
        d = c.act(np.array([angle, 10.0]), r)
        applied.append(d.v)
        assert d.u == float(np.clip(np.round(d.u_opt + v * 120.0), 0.0, 120.0))
        v += 0.1 * (r - angle) / 130.0
    assert applied[0] == 0.0  # v_0 = 0
    expected = np.cumsum([0.0] + [0.1 * (r - a) / 130.0 * 120.0 for a in angles[:-1]])
    np.testing.assert_allclose(applied, expected, rtol=1e-12)


# ----------------------------------------------------------------------------- random candidates
def test_random_candidates_reproducible_and_within_bounds(data, fitted) -> None:
    def draws(seed: int, m: int = 50) -> list[np.ndarray]:
        c = PmolocController(
            PmolocConfig(**BOUNDS, candidates="random", num_candidates=m, seed=seed)
        )
        return [c.candidates() for _ in range(3)]

    a, b, other = draws(3), draws(3), draws(4)
    for x, y, z in zip(a, b, other, strict=True):
        np.testing.assert_array_equal(x, y)
        assert not np.allclose(x, z)
        assert x.shape == (50,) and (x >= 0.0).all() and (x <= 120.0).all()
    assert not np.allclose(a[0], a[1])  # a fresh draw per decision
    expected = seeding.rng(3, "candidates").uniform(0.0, 120.0, 50)  # the candidates stream
    np.testing.assert_array_equal(a[0], expected)

    # the decision is the brute-force optimum over exactly those candidates
    c = PmolocController(PmolocConfig(**BOUNDS, candidates="random", num_candidates=50, seed=3))
    c.model = fitted.model
    x, r = np.array([50.0, 40.0]), 55.0
    u_opt, cost_opt = c.optimal_action(x, r)
    cost, _, best = brute_force(c, x, r, expected)
    assert u_opt == expected[best] and cost_opt == pytest.approx(cost[best], abs=1e-7)


def test_random_candidates_accept_integral_float_count() -> None:
    c = PmolocController(PmolocConfig(**BOUNDS, candidates="random", num_candidates=12.0))
    assert c.candidates().shape == (12,)


# ----------------------------------------------------------------------------- cost choice
class StubModel:
    """A model whose next angle is far above the target for every candidate, with a variance
    growing with ``u``: where the variance matters."""

    def __init__(self, offset_deg: float) -> None:
        self.offset = offset_deg
        self.calls = 0

    def predict(self, x, U, outputs=None):
        assert outputs == (ANGLE,)  # only the angle enters the cost
        self.calls += 1
        u = np.asarray(U, float).reshape(-1)
        mean = np.full((len(u), 1), 60.0 + self.offset)
        var = ((u / 120.0 * 30.0) ** 2 + 1e-6)[:, None]  # sd from 0 to 30 deg
        return mean, var


@pytest.mark.parametrize("offset", [40.0, -40.0])
def test_saturating_and_quadratic_costs_treat_variance_differently(offset: float) -> None:
    """Far from the target (~3 σc), the saturating cost prefers the uncertain candidate (it may
    land near the target, PILCO's exploration), the quadratic one the certain candidate."""
    choice = {}
    for cost in ("saturating", "quadratic"):
        c = PmolocController(PmolocConfig(**BOUNDS, cost=cost, error_gain=0.0))
        c.model = stub = StubModel(offset)
        d = c.act(np.array([60.0, 60.0]), 60.0)
        assert stub.calls == 1  # one vectorised model call per decision
        choice[cost] = d
        # the reported expected cost is the chosen cost function at the chosen candidate
        m, v = stub.predict(None, np.array([d.u_opt]), outputs=(ANGLE,))
        fn = expected_saturating_cost if cost == "saturating" else expected_quadratic_cost
        assert d.expected_cost == pytest.approx(
            float(fn((m[0, 0]) / 130.0, v[0, 0] / 130.0**2, 60.0 / 130.0, 0.1)), rel=1e-12
        )
    assert choice["saturating"].u_opt == 120.0  # largest variance
    assert choice["quadratic"].u_opt == 0.0  # smallest variance


def test_quadratic_controller_uses_the_quadratic_cost(data) -> None:
    controller = make_controller(data, cost="quadratic")
    x, r = np.array([50.0, 40.0]), 55.0
    u_opt, cost_opt = controller.optimal_action(x, r)
    cost, mu, best = brute_force(controller, x, r, GRID)  # quadratic brute force
    # the cached and generic variances agree to ~2e-5 (tests/test_gp.py); w s² dominates here
    assert u_opt == GRID[best] and cost_opt == pytest.approx(cost[best], rel=1e-4)
    _, var = controller.model.predict(x, np.array([[u_opt]]))
    assert cost_opt >= var[0, ANGLE] / 130.0**2 / 0.1**2  # E[C] >= w s²: the variance term
    # out of reach (at most ~66 deg from here): w (Δ/130)² ~ 17, where the saturating is < 1
    u_far, cost_far = controller.optimal_action(x, 120.0)
    assert u_far > 115.0 and cost_far > 10.0


def latent_variance_reference(model, Z, e: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``sf² − k*ᵀK⁻¹k*`` of output ``e`` at normalised inputs ``Z``, in extended precision
    (``np.longdouble``: a Cholesky factorisation and forward substitution of the model's own
    ``K = L Lᵀ``), the float64 rounding bound of the Cholesky-based evaluation, and that of
    the mean ``k*ᵀα`` (``γ_N Σ|k_i α_i|``; ``α`` is the model's own).

    The bound (Higham, *Accuracy and Stability*, Thms 8.5 and 10.3): the float64 solve is
    exact for ``K + ΔK``, ``|ΔK| ≤ γ_{N+1} |L||Lᵀ|``, which moves ``k*ᵀK⁻¹k*`` by at most
    ``γ_{N+1} ‖|L||Lᵀ|‖ ‖K⁻¹k*‖²``; the difference ``sf² − q`` adds ``γ_{N+2} (sf² + q)``.
    Forming ``k*ᵀK⁻¹k*`` through an explicit ``K⁻¹`` instead sums terms up to
    ``Σ|k_i K⁻¹_ij k_j|`` ~1e4 x the result here, which is why the reference is not that.
    """
    import torch

    Lf = model.chol[e].numpy()
    K = Lf.astype(np.longdouble) @ Lf.T.astype(np.longdouble)
    N = len(K)
    R = np.zeros_like(K)  # the longdouble Cholesky factor of K
    for j in range(N):
        R[j, j] = np.sqrt(K[j, j] - R[j, :j] @ R[j, :j])
        R[j + 1 :, j] = (K[j + 1 :, j] - R[j + 1 :, :j] @ R[j, :j]) / R[j, j]
    ks = model.kernel(torch.as_tensor(Z), e).numpy()  # M x N, the same float64 k* as the model
    V = ks.T.astype(np.longdouble)
    for i in range(N):  # forward substitution R V = k*, all M right-hand sides at once
        V[i] = (V[i] - R[i, :i] @ V[:i]) / R[i, i]
    sf2 = float(model.signal_var[e])
    q = (V * V).sum(0)
    u = np.finfo(float).eps / 2
    gamma = lambda n: n * u / (1 - n * u)  # noqa: E731
    a = np.linalg.solve(Lf @ Lf.T, ks.T)  # K⁻¹k*, for the bound only
    LL = np.abs(Lf) @ np.abs(Lf.T)
    bound = gamma(N + 1) * np.linalg.norm(LL, 2) * (a * a).sum(0) + gamma(N + 2) * (sf2 + q)
    mean_bound = gamma(N) * (np.abs(ks) @ np.abs(model.alpha[e].numpy()))
    return (np.longdouble(sf2) - q).astype(float), bound.astype(float), mean_bound


@pytest.mark.parametrize("cost", ["saturating", "quadratic"])
def test_latent_variance_is_the_model_uncertainty_without_the_noise(data, cost: str) -> None:
    """``variance="latent"``: the cost sees ``sf² − k*ᵀK⁻¹k*`` (checked against an
    extended-precision evaluation, within the float64 rounding bound of the Cholesky-based
    one), not the total ``+ σn²``; the pick is that cost's argmin."""
    total = make_controller(data, cost=cost)
    latent = make_controller(data, cost=cost, variance="latent")
    x, r = np.array([50.0, 40.0]), 55.0
    model, span = latent.model, 130.0
    Z = model.normalise_inputs(np.tile(x, (len(GRID), 1)), GRID[:, None])
    var_f, bound, dm = latent_variance_reference(model, Z, ANGLE)
    mean, var = model.predict(x, GRID[:, None], outputs=(ANGLE,))
    # the latent variance is 2e-7..1e-6 here, below the noise σn² ~ 6e-6 (dense data: the point)
    noise = float(model.noise_var[ANGLE])
    assert var_f.min() > 1e-7 and var_f.max() < noise
    # var / span² − σn²: the scaling and the subtraction round too (a few u of each size)
    u = np.finfo(float).eps / 2
    bound = bound + 4 * u * (var[:, 0] / span**2 + noise)
    assert np.all(np.abs(var[:, 0] / span**2 - noise - var_f) <= bound)
    # the cost at the reference, ± what the variance's bound and the mean's rounding can move it
    fn = expected_saturating_cost if cost == "saturating" else expected_quadratic_cost
    m = mean[:, 0] / span
    dm = dm + 4 * u * np.abs(m)
    expected = fn(m, var_f, r / span, 0.1)
    spread = np.max(
        [
            np.abs(fn(m + sm * dm, np.maximum(var_f + sv * bound, 0.0), r / span, 0.1) - expected)
            for sm in (-1, 1)
            for sv in (-1, 1)
        ],
        0,
    )
    u_opt, cost_opt = latent.optimal_action(x, r)
    best = int(np.argmin(expected))
    assert abs(cost_opt - expected[best]) <= spread[best] + 4 * u * expected[best]
    # the pick is the argmin unless a rival lies within the rounding of the minimum
    rivals = expected - expected[best] <= spread + spread[best]
    assert u_opt in GRID[rivals]
    # the total variance's cost is larger at the same candidate (the noise adds to E[C])
    assert total.optimal_action(x, r)[1] > cost_opt


def test_variance_option_is_validated() -> None:
    with pytest.raises(ConfigError, match="controller.variance.*'noise'"):
        PmolocConfig(**BOUNDS, variance="noise")


def test_num_candidates_bounded_also_when_built_in_code() -> None:
    from pmoloc.controllers.pmoloc import MAX_CANDIDATES

    PmolocConfig(**BOUNDS, num_candidates=MAX_CANDIDATES)
    with pytest.raises(ConfigError, match="controller.num_candidates.*at most"):
        PmolocConfig(**BOUNDS, num_candidates=MAX_CANDIDATES + 1)


class FarModel:
    """Every candidate far from a 60° target at σc = 0.01: ``u = 0`` lands 40° above it,
    ``u = 120`` 20° above, in between linearly; the sensor's noise as the variance."""

    def predict(self, x, U, outputs=None):
        u = np.asarray(U, float).reshape(-1)
        mean = (100.0 - u / 120.0 * 20.0)[:, None]
        return mean, np.full((len(u), 1), 0.25**2)


def test_narrow_cost_width_still_chooses_the_nearest_far_candidate() -> None:
    """E[C] rounds to 1.0 for every candidate here (a tie its argmin broke at candidate 0,
    the farthest); the controller ranks by −log(1 − E[C]) and takes the nearest, and still
    reports E[C] itself."""
    c = PmolocController(PmolocConfig(**BOUNDS, sigma_c=0.01, error_gain=0.0))
    c.model = FarModel()
    mean, var = c.model.predict(None, GRID[:, None])
    assert np.all(expected_saturating_cost(mean / 130.0, var / 130.0**2, 60 / 130.0, 0.01) == 1.0)
    d = c.act(np.array([60.0, 60.0]), 60.0)
    assert d.u_opt == 120.0  # 20° away, not u = 0 (40° away)
    assert d.expected_cost == 1.0
