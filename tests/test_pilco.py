"""Tests of PILCO (``pmoloc.controllers.pilco``, ``pilco_mm``; DESIGN §5).

Every closed form is checked against Monte-Carlo sampling (seeded; tolerance ``K_SE`` standard
errors of the Monte-Carlo estimate plus a small absolute slack), the fused kernel sum against
autograd's finite differences, and the whole controller on a toy linear plant.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pmoloc.controllers.costs import expected_saturating_cost_general
from pmoloc.controllers.pilco import PilcoConfig, PilcoController, RBFPolicy, build_pilco
from pmoloc.controllers.pilco_mm import (
    POLICY_VAR_JITTER,
    SEPosterior,
    _WeightedExpSum,
    gp_moments,
    policy_moments,
    propagate,
    sat_moments,
    saturating_cost,
    sin_moments,
    squash_point,
)
from pmoloc.errors import ConfigError, ModelError
from pmoloc.models.gp import GPConfig, GPDynamicsModel
from pmoloc.types import Controller

DT = torch.float64
K_SE = 5.0  # tolerance in Monte-Carlo standard errors
NS = 100_000  # Monte-Carlo samples
RELATIVE: dict[str, float] = {}  # largest relative errors seen, printed with ``pytest -s``
X_LOW, X_HIGH = np.array([0.0, 0.0]), np.array([130.0, 120.0])


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def gaussian(m: torch.Tensor, S: torch.Tensor, n: int, seed: int) -> torch.Tensor:
    L = torch.linalg.cholesky(S)
    return m + torch.randn(n, len(m), generator=gen(seed), dtype=DT) @ L.T


def random_cov(d: int, scale: float, seed: int) -> torch.Tensor:
    A = torch.randn(d, d, generator=gen(seed), dtype=DT) * scale
    return A @ A.T + 1e-6 * torch.eye(d, dtype=DT)


def mc_mean_cov(y: torch.Tensor):
    """Sample mean and covariance of ``n x E`` samples, with their standard errors."""
    n = len(y)
    mean = y.mean(0)
    c = y - mean
    prod = c[:, :, None] * c[:, None, :]
    return mean, prod.mean(0), y.std(0) / math.sqrt(n), prod.std(0) / math.sqrt(n)


def mc_cross(z: torch.Tensor, y: torch.Tensor):
    """``cov(z, y)`` (``D x E``) and its standard error."""
    prod = (z - z.mean(0))[:, :, None] * (y - y.mean(0))[:, None, :]
    return prod.mean(0), prod.std(0) / math.sqrt(len(z))


def assert_mc(name: str, closed, mc, se, atol: float = 1e-9) -> float:
    """``|closed − mc| ≤ K_SE · se + atol`` elementwise.

    Returns the largest relative error ``|closed − mc| / |mc|`` over the entries that the
    sampling resolves (``|mc| > 10 se``), for the report.
    """
    closed, mc, se = (torch.as_tensor(a, dtype=DT) for a in (closed, mc, se))
    err = (closed - mc).abs()
    assert (err <= K_SE * se + atol).all(), f"{name}: closed {closed} mc {mc} se {se}"
    resolved = mc.abs() > 10 * se
    rel = err[resolved] / mc.abs()[resolved]
    RELATIVE[name] = max(RELATIVE.get(name, 0.0), float(rel.max()) if rel.numel() else 0.0)
    return RELATIVE[name]


# ----------------------------------------------------------------------------- fixtures
def smooth_next(X: np.ndarray, U: np.ndarray) -> np.ndarray:
    angle, pressure, u = X[:, 0], X[:, 1], U[:, 0]
    static = 130.0 * (1.0 - np.exp(-1.5 * u / 120.0)) / (1.0 - np.exp(-1.5))
    return np.column_stack(
        [
            angle + 0.5 * (static - angle) + 5.0 * np.sin(angle / 20.0),
            pressure + 0.7 * (u - pressure),
        ]
    )


@pytest.fixture(scope="module")
def dyn_model() -> GPDynamicsModel:
    rng = np.random.default_rng(0)
    X = rng.uniform(X_LOW, X_HIGH, (60, 2))
    U = rng.uniform(0.0, 120.0, (60, 1))
    Y = smooth_next(X, U) + rng.normal(0.0, 0.5, (60, 2))
    model = GPDynamicsModel(X_LOW, X_HIGH, [0.0], [120.0], GPConfig(noise_floor=1e-6))
    model.fit(X, U, Y)
    return model


@pytest.fixture(scope="module")
def policy() -> SEPosterior:
    pol = RBFPolicy(30, 2)
    theta = pol.initial(seed=1, lengthscale=0.3)
    centres, targets, log_ls = pol.unpack(theta)
    targets = torch.randn(30, 1, generator=gen(2), dtype=DT)  # a non-trivial function
    theta = torch.cat([centres.reshape(-1), targets.reshape(-1), log_ls])
    return pol.posterior(theta)


def gp_samples(model: GPDynamicsModel, z: torch.Tensor):
    """Posterior mean ``μ(z)`` and latent variance ``var f(z)`` (``n x E``) at samples."""
    mu, var = [], []
    for e in range(model.E):
        ks = model.kernel(z, e)
        mu.append(ks @ model.alpha[e])
        var.append(model.signal_var[e] - ((ks @ model.K_inv[e]) * ks).sum(1))
    return torch.stack(mu, 1), torch.stack(var, 1)


# ----------------------------------------------------------------------------- GP moments
GP_CASES = {
    "tight": (torch.tensor([0.4, 0.5, 0.6], dtype=DT), 0.01),
    "medium": (torch.tensor([0.3, 0.6, 0.5], dtype=DT), 0.1),
    "broad": (torch.tensor([0.5, 0.5, 0.5], dtype=DT), 0.3),
}


@pytest.mark.parametrize("case", list(GP_CASES))
def test_gp_moment_matching_matches_monte_carlo(dyn_model, case: str) -> None:
    """Mean, covariance (law of total covariance: ``cov_z μ(z) + E_z diag var f(z)``, noise
    excluded) and input–output covariance of the GP at ``z ~ N(m, S)``."""
    m, scale = GP_CASES[case]
    S = random_cov(3, scale, seed=3)
    M, V, C = gp_moments(SEPosterior.from_model(dyn_model), m, S)
    z = gaussian(m, S, NS, seed=4)
    mu, var = gp_samples(dyn_model, z)
    mean, cov, se_mean, se_cov = mc_mean_cov(mu)
    cov = cov + torch.diag(var.mean(0))
    se_cov = se_cov + torch.diag(var.std(0) / math.sqrt(NS))
    cross, se_cross = mc_cross(z, mu)
    assert_mc(f"gp {case} mean", M, mean, se_mean)
    assert_mc(f"gp {case} cov", V, cov, se_cov)
    assert_mc(f"gp {case} cross", S @ C, cross, se_cross)
    assert torch.allclose(V, V.T) and (torch.linalg.eigvalsh(V) > 0).all()


def test_weighted_exp_sum_gradients() -> None:
    A = torch.randn(2, 5, 3, generator=gen(5), dtype=DT, requires_grad=True)
    B = torch.randn(2, 4, 3, generator=gen(6), dtype=DT, requires_grad=True)
    W = torch.randn(2, 5, 4, generator=gen(7), dtype=DT)
    assert torch.autograd.gradcheck(lambda a, b: _WeightedExpSum.apply(a, b, W), (A, B))
    W.requires_grad_(True)
    assert torch.autograd.gradcheck(_WeightedExpSum.apply, (A, B, W))
    ref = (W * torch.exp(A @ B.transpose(1, 2))).sum((1, 2))
    assert torch.allclose(_WeightedExpSum.apply(A, B, W), ref)


# ----------------------------------------------------------------------------- policy
@pytest.mark.parametrize("scale", [0.02, 0.2])
def test_rbf_network_moment_matching_matches_monte_carlo(policy, scale: float) -> None:
    """The mean-of-GP policy has no function uncertainty: the moments of ``π(x)``."""
    m = torch.tensor([0.4, 0.6], dtype=DT)
    S = random_cov(2, scale, seed=8)
    M, V, C = gp_moments(policy, m, S)
    x = gaussian(m, S, NS, seed=9)
    y = RBFPolicy.mean(policy, x)
    mean, cov, se_mean, se_cov = mc_mean_cov(y)
    cross, se_cross = mc_cross(x, y)
    assert_mc(f"rbf {scale} mean", M, mean, se_mean)
    assert_mc(f"rbf {scale} var", V - POLICY_VAR_JITTER, cov, se_cov)
    assert_mc(f"rbf {scale} cross", S @ C, cross, se_cross)


@pytest.mark.parametrize("squash", ["gsin", "gsat"])
@pytest.mark.parametrize(("mu", "var"), [(0.3, 0.01), (1.2, 0.5), (-2.0, 3.0)])
def test_squashing_moments_match_monte_carlo(squash: str, mu: float, var: float) -> None:
    m, V = torch.tensor([mu], dtype=DT), torch.tensor([[var]], dtype=DT)
    fn = sat_moments if squash == "gsat" else lambda a, b: sin_moments(a, b, torch.ones(1))
    M, S, C = fn(m, V)
    z = gaussian(m, V, NS, seed=10)
    y = squash_point(z, squash)
    mean, cov, se_mean, se_cov = mc_mean_cov(y)
    cross, se_cross = mc_cross(z, y)
    assert_mc(f"{squash} {mu} mean", M, mean, se_mean)
    assert_mc(f"{squash} {mu} var", S, cov, se_cov)
    assert_mc(f"{squash} {mu} cross", V @ C, cross, se_cross)


def test_sin_moments_of_a_correlated_vector() -> None:
    m = torch.tensor([0.5, -1.0, 2.0], dtype=DT)
    V = random_cov(3, 0.7, seed=11)
    e = torch.tensor([1.0, 2.0, 0.5], dtype=DT)
    M, S, C = sin_moments(m, V, e)
    z = gaussian(m, V, NS, seed=12)
    y = e * torch.sin(z)
    mean, cov, se_mean, se_cov = mc_mean_cov(y)
    cross, se_cross = mc_cross(z, y)
    assert_mc("sin3 mean", M, mean, se_mean)
    assert_mc("sin3 cov", S, cov, se_cov)
    assert_mc("sin3 cross", V @ C, cross, se_cross)


@pytest.mark.parametrize("squash", ["gsin", "gsat"])
def test_squashed_policy_moments_match_monte_carlo(policy, squash: str) -> None:
    """RBF network then squashing into the normalised box, ``u = ½ + ½ squash(π(x))``.

    PILCO (``conCat``) treats ``(x, z = π(x))`` as jointly Gaussian with the matched moments
    of the network, then squashes ``z`` exactly: under that joint law every moment is exact.
    Against the true nonlinear ``π`` it is an approximation, close for a tight input.
    """
    m = torch.tensor([0.5, 0.4], dtype=DT)
    S = random_cov(2, 0.15, seed=13)
    M, V, C = policy_moments(policy, m, S, squash)
    Mz, Vz, Cz = gp_moments(policy, m, S)
    joint_m = torch.cat([m, Mz])
    q = S @ Cz
    joint_S = torch.cat([torch.cat([S, q], 1), torch.cat([q.T, Vz], 1)])
    xz = gaussian(joint_m, joint_S, NS, seed=14)
    x, u = xz[:, :2], 0.5 + 0.5 * squash_point(xz[:, 2:], squash)
    mean, cov, se_mean, se_cov = mc_mean_cov(u)
    cross, se_cross = mc_cross(x, u)
    assert_mc(f"policy {squash} mean", M, mean, se_mean)
    assert_mc(f"policy {squash} var", V, cov, se_cov)
    assert_mc(f"policy {squash} cross", S @ C, cross, se_cross)

    S = random_cov(2, 0.01, seed=13)  # tight: the network is nearly linear over the input
    M, V, C = policy_moments(policy, m, S, squash)
    x = gaussian(m, S, NS, seed=15)
    u = 0.5 + 0.5 * squash_point(RBFPolicy.mean(policy, x), squash)
    assert ((u >= 0) & (u <= 1)).all()
    assert abs(float(M[0]) - float(u.mean())) < 0.05 * float(u.std())
    assert float(V[0, 0]) == pytest.approx(float(u.var()), rel=0.1)
    assert torch.allclose(S @ C, mc_cross(x, u)[0], rtol=0.1, atol=1e-7)


# ----------------------------------------------------------------------------- cost
@pytest.mark.parametrize(
    ("mu", "var", "width"), [(0.5, 1e-4, 0.01), (0.52, 4e-4, 0.01), (0.3, 0.01, 0.1)]
)
def test_expected_saturating_cost_matches_monte_carlo(mu: float, var: float, width: float):
    m = torch.tensor([mu, 0.4], dtype=DT)
    S = torch.tensor([[var, 0.3 * var], [0.3 * var, 2 * var]], dtype=DT)
    r = 0.51
    closed = saturating_cost(m, S, r, width)
    x = gaussian(m, S, NS, seed=15)
    c = 1.0 - torch.exp(-0.5 * (x[:, 0] - r) ** 2 / width**2)
    assert_mc(f"cost {mu} {var}", closed, c.mean(), c.std() / math.sqrt(NS))
    W = np.diag([1.0 / width**2, 0.0])  # the full-matrix formula (lossSat)
    general = expected_saturating_cost_general(m.numpy(), S.numpy(), np.array([r, 0.0]), W)
    assert float(closed) == pytest.approx(general, rel=1e-12)


# ----------------------------------------------------------------------------- propagation
def test_one_step_propagation_is_exact_for_a_gaussian_joint(dyn_model, policy) -> None:
    """Given the moment-matched Gaussian joint of ``[x, u]``, the next state's moments are
    exact: ``x' = x + f(x, u)`` sampled from that joint and the GP (mean plus latent noise)."""
    dyn = SEPosterior.from_model(dyn_model)
    m = torch.tensor([0.4, 0.45], dtype=DT)
    S = random_cov(2, 0.03, seed=16)
    m1, S1 = propagate(m, S, policy, dyn, "gsat")
    Mu, Vu, Cu = policy_moments(policy, m, S, "gsat")
    q = S @ Cu
    xu = gaussian(
        torch.cat([m, Mu]), torch.cat([torch.cat([S, q], 1), torch.cat([q.T, Vu], 1)]), NS, 19
    )
    mu, var = gp_samples(dyn_model, xu)
    x1 = xu[:, :2] + mu + var.sqrt() * torch.randn(NS, 2, generator=gen(20), dtype=DT)
    mean, cov, se_mean, se_cov = mc_mean_cov(x1)
    assert_mc("propagate 1 mean", m1, mean, se_mean)
    assert_mc("propagate 1 cov", S1, cov, se_cov)


def test_propagation_matches_monte_carlo_rollouts(dyn_model) -> None:
    """Five steps of the moment-matched state law against sampled rollouts through the true
    nonlinear policy: ``u = ½ + ½ gsat(π(x))``, ``x' = x + μ(x, u) + sqrt(var f) ξ``. Moment
    matching replaces each step's joint by a Gaussian, so the agreement is to a few % of the
    spread (for a smooth policy such as the controller's initial one): 5 % of the standard
    deviation in the mean, 10 % in the standard deviation."""
    dyn = SEPosterior.from_model(dyn_model)
    pol = RBFPolicy(30, 2)
    policy = pol.posterior(pol.initial(seed=1, lengthscale=1.0))
    m = torch.tensor([0.4, 0.45], dtype=DT)
    S = random_cov(2, 0.03, seed=16)
    x = gaussian(m, S, 40_000, seed=17)
    g = gen(18)
    for t in range(5):
        m, S = propagate(m, S, policy, dyn, "gsat")
        u = 0.5 + 0.5 * squash_point(RBFPolicy.mean(policy, x), "gsat")
        mu, var = gp_samples(dyn_model, torch.cat([x, u], 1))
        x = x + mu + var.clamp_min(0).sqrt() * torch.randn(x.shape, generator=g, dtype=DT)
        sd = x.std(0)
        err_m, err_s = ((m - x.mean(0)).abs() / sd).max(), (S.diagonal().sqrt() / sd - 1).abs()
        RELATIVE[f"rollout step {t + 1} mean/sd"] = float(err_m)
        RELATIVE[f"rollout step {t + 1} sd"] = float(err_s.max())
        assert err_m < 0.05 and (err_s < 0.1).all(), (t, m, x.mean(0), S.diagonal(), sd)


def test_gradients_flow_to_every_policy_parameter(dyn_model) -> None:
    cfg = PilcoConfig(0.0, 120.0, 0.0, 130.0, horizon=5, num_basis=20, init_lengthscale=1.0)
    ctrl = PilcoController(cfg)
    ctrl._dynamics = SEPosterior.from_model(dyn_model)
    theta = ctrl.theta.clone().requires_grad_(True)
    m0, S0 = ctrl.initial_distribution(np.array([40.0, 30.0]))
    loss, J = ctrl.objective(theta, m0, S0, target=0.45)
    loss.backward()
    assert torch.isfinite(theta.grad).all() and 0.0 < float(J.detach()) < 5.0
    centres, targets, log_ls = ctrl.policy.unpack(theta.grad)
    assert centres.abs().sum() > 0 and targets.abs().sum() > 0 and log_ls.abs().sum() > 0


# ----------------------------------------------------------------------------- controller
class ToyPlant:
    """Linear first-order plant in normalised units: ``a' = 0.7 a + 0.3 u``, ``p' = u``
    (angle ``a`` on ``[0, 130]`` deg, pressure ``p`` and command ``u`` on ``[0, 120]`` kPa)."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self.x = np.array([10.0, 0.0])

    def step(self, u: float) -> np.ndarray:
        a = 0.7 * self.x[0] / 130.0 + 0.3 * u / 120.0
        self.x = np.array([130.0 * a, u]) + self.rng.normal(0.0, 0.1, 2)
        return self.x.copy()


def test_pilco_drives_a_toy_linear_plant_to_the_target() -> None:
    plant = ToyPlant()
    rng = np.random.default_rng(1)
    X, U, Y = [], [], []
    for _ in range(40):  # random actions
        u = float(rng.uniform(0.0, 120.0))
        X.append(plant.x.copy())
        U.append([u])
        Y.append(plant.step(u))
    cfg = PilcoConfig(0.0, 120.0, 0.0, 130.0, horizon=15, num_basis=30, max_evals=30,
                      init_lengthscale=1.0)  # fmt: skip
    ctrl = PilcoController(cfg, GPConfig(noise_floor=1e-6))
    assert isinstance(ctrl, Controller)
    ctrl.learn(np.array(X), np.array(U), np.array(Y))
    target = 80.0
    ctrl.begin_iteration(np.full(30, target))
    angles = []
    for _ in range(30):
        d = ctrl.act(plant.x, target)
        assert cfg.u_min <= d.u <= cfg.u_max and d.u == round(d.u) and d.u_opt == d.u
        angles.append(plant.step(d.u)[0])
    (opt,) = ctrl.history
    assert opt.status == "optimised" and opt.final_cost < opt.initial_cost, opt
    assert abs(np.mean(angles[-10:]) - target) < 3.0, angles


def test_failed_optimisation_keeps_the_previous_policy(dyn_model, monkeypatch) -> None:
    ctrl = PilcoController(PilcoConfig(0.0, 120.0, 0.0, 130.0, horizon=3, num_basis=10))
    ctrl._dynamics = SEPosterior.from_model(dyn_model)
    before = ctrl.theta.clone()

    def broken(*args, **kwargs):
        raise torch.linalg.LinAlgError("cholesky failed")

    monkeypatch.setattr(ctrl, "objective", broken)
    result = ctrl.optimise(np.array([50.0, 40.0]), 60.0)
    assert result.status == "failed" and torch.equal(ctrl.theta, before)
    assert 0.0 <= ctrl.act(np.array([50.0, 40.0]), 60.0).u <= 120.0


def test_begin_iteration_needs_a_model() -> None:
    ctrl = PilcoController(PilcoConfig(0.0, 120.0, 0.0, 130.0))
    with pytest.raises(ModelError):
        ctrl.begin_iteration(np.full(5, 50.0))


# ----------------------------------------------------------------------------- config
class Act:
    u_min, u_max, x_min, x_max = 0.0, 120.0, 0.0, 130.0


def test_builder_reads_the_config_section() -> None:
    section = {"name": "pilco", "horizon": 30, "num_basis": 100, "cost_width": 0.01,
               "max_evals": 9, "squash": "gsin", "seed": 3,
               "model": {"noise_floor": 1e-4, "first_iters": 60}}  # fmt: skip
    ctrl = build_pilco(section, Act())
    assert ctrl.name == "pilco" and ctrl.config.max_evals == 9 and ctrl.config.squash == "gsin"
    assert ctrl.config.u_max == 120.0 and ctrl.model.config.noise_floor == 1e-4
    assert section["model"] == {"noise_floor": 1e-4, "first_iters": 60}  # not consumed


def test_config_file_builds() -> None:
    from pathlib import Path

    from omegaconf import OmegaConf

    conf = Path(__file__).resolve().parents[1] / "conf" / "controller" / "pilco.yaml"
    cfg = OmegaConf.create({"seed": 7, "controller": OmegaConf.load(conf)})
    section = OmegaConf.to_container(cfg, resolve=True)["controller"]
    ctrl = build_pilco(section, Act())
    c = ctrl.config
    assert (c.horizon, c.num_basis, c.cost_width, c.seed) == (30, 100, 0.01, 7)
    assert ctrl.model.config.noise_floor >= 1e-4


@pytest.mark.parametrize(
    ("key", "value"),
    [("horizon", 0), ("num_basis", 2.5), ("cost_width", -1.0), ("max_evals", 0),
     ("squash", "tanh"), ("init_state_std", 0.0), ("objective", "cubic"), ("bogus", 1)],
)  # fmt: skip
def test_builder_names_the_bad_key(key: str, value) -> None:
    with pytest.raises(ConfigError, match=f"controller.{key}"):
        build_pilco({"name": "pilco", key: value}, Act())
    with pytest.raises(ConfigError, match="controller.model.noise_floor"):
        build_pilco({"name": "pilco", "model": {"noise_floor": 0.0}}, Act())


def test_zz_report_relative_errors() -> None:
    """Print the largest relative Monte-Carlo errors of this module (``pytest -s``)."""
    for name, rel in sorted(RELATIVE.items()):
        print(f"{name:28s} {rel:.2e}")
