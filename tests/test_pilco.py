"""Tests of PILCO (``pmoloc.controllers.pilco.controller``, ``pilco_mm``; docs/baselines.md).

Every closed form is checked against Monte-Carlo sampling (seeded; tolerance ``K_SE`` standard
errors of the Monte-Carlo estimate plus a small absolute slack), the fused kernel sum against
autograd's finite differences, and the whole controller on a toy linear plant.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pmoloc.config.builders.pilco import build_pilco
from pmoloc.controllers.costs import expected_saturating_cost_general
from pmoloc.controllers.pilco.controller import PilcoConfig, PilcoController, RBFPolicy
from pmoloc.errors import ConfigError, ModelError
from pmoloc.models.gp import GPConfig, GPDynamicsModel
from pmoloc.models.moments import (
    POLICY_VAR_JITTER,
    SEPosterior,
    gp_moments,
    policy_moments,
    propagate,
    sat_moments,
    saturating_cost,
    sin_moments,
    squash_point,
)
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


def fixed_policy(pol: RBFPolicy, seed: int, lengthscale: float) -> torch.Tensor:
    """A fixed smooth policy for the moment checks, independent of the controller's
    initialisation (whose streams are :mod:`pmoloc.seeding`'s): scrambled-Sobol centres and
    ``0.1 · N(0, 1)`` targets, both from torch seed ``seed``, lengthscales ``lengthscale``."""
    centres = torch.quasirandom.SobolEngine(pol.nx, scramble=True, seed=seed).draw(
        pol.num_basis, dtype=DT
    )
    targets = 0.1 * torch.randn(pol.num_basis, pol.nu, generator=gen(seed), dtype=DT)
    log_ls = torch.full((pol.nx,), math.log(lengthscale), dtype=DT)
    return torch.cat([centres.reshape(-1), targets.reshape(-1), log_ls])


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


def noisy_transitions(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` transitions of :func:`smooth_next` from uniform states and commands, with noise."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(X_LOW, X_HIGH, (n, 2))
    U = rng.uniform(0.0, 120.0, (n, 1))
    return X, U, smooth_next(X, U) + rng.normal(0.0, 0.5, (n, 2))


@pytest.fixture(scope="module")
def dyn_data() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return noisy_transitions(60, seed=0)


@pytest.fixture(scope="module")
def dyn_model(dyn_data) -> GPDynamicsModel:
    model = GPDynamicsModel(X_LOW, X_HIGH, [0.0], [120.0], GPConfig(noise_floor=1e-6))
    model.fit(*dyn_data)
    return model


def learned(cfg: PilcoConfig, data: tuple[np.ndarray, ...]) -> PilcoController:
    """A controller whose dynamics model is learned on ``data`` with ``dyn_model``'s options
    and ranges (the actuator's)."""
    ctrl = PilcoController(cfg, GPConfig(noise_floor=1e-6))
    ctrl.learn(*data)
    return ctrl


@pytest.fixture(scope="module")
def policy() -> SEPosterior:
    pol = RBFPolicy(30, 2)
    theta = fixed_policy(pol, seed=1, lengthscale=0.3)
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


def plain_moments(post: SEPosterior, m: torch.Tensor, S: torch.Tensor):
    """The moments of :func:`gp_moments` written term by term (Deisenroth's thesis, eqs.
    2.43-2.55), every pair ``(a, b)`` and every ``Q`` entry by plain tensor algebra: the
    autograd oracle of the fused node's hand-written gradient."""
    X, beta, ls, sf2 = post.inputs, post.beta, post.lengthscales, post.signal_var
    E, D = ls.shape
    nu = X - m
    I = torch.eye(D, dtype=DT)
    M, C = [], []
    for a in range(E):
        La = torch.diag(ls[a] ** 2)
        iSL = torch.linalg.inv(S + La)
        q = (
            sf2[a]
            * torch.sqrt(torch.det(La) / torch.det(S + La))
            * torch.exp(-0.5 * ((nu @ iSL) * nu).sum(1))
        )
        M.append((beta[a] * q).sum())
        C.append(((nu @ iSL) * (beta[a] * q)[:, None]).sum(0))
    M = torch.stack(M)
    V = torch.zeros(E, E, dtype=DT)
    for a in range(E):
        for b in range(E):
            iLa, iLb = torch.diag(ls[a] ** -2), torch.diag(ls[b] ** -2)
            R = S @ (iLa + iLb) + I
            ka = torch.log(sf2[a]) - 0.5 * ((nu @ iLa) * nu).sum(1)
            kb = torch.log(sf2[b]) - 0.5 * ((nu @ iLb) * nu).sum(1)
            z = (nu @ iLa)[:, None, :] + (nu @ iLb)[None, :, :]  # N x N x D
            quad = 0.5 * ((z @ torch.linalg.solve(R, S)) * z).sum(-1)
            Q = torch.exp(ka[:, None] + kb[None, :] + quad) / torch.sqrt(torch.det(R))
            Wab = beta[a][:, None] * beta[b][None, :]
            extra = 0.0
            if a == b:
                if post.K_inv is not None:
                    Wab = Wab - post.K_inv[a]
                    extra = sf2[a]
                else:
                    extra = POLICY_VAR_JITTER
            value = (Wab * Q).sum() + extra - M[a] * M[b]
            V = V.index_put((torch.tensor(a), torch.tensor(b)), value)
    return M, V, torch.stack(C, 1)


def two_output_policy() -> SEPosterior:
    """A mean-of-GP with two outputs (two controls): the pair ``(0, 1)`` has its own terms."""
    X = torch.rand(12, 2, generator=gen(27), dtype=DT)
    beta = torch.randn(2, 12, generator=gen(28), dtype=DT)
    ls = torch.tensor([[0.3, 0.5], [0.6, 0.2]], dtype=DT)
    return SEPosterior(X, beta, ls, torch.ones(2, dtype=DT))


def test_fused_moments_and_their_gradient_match_plain_autograd(dyn_model, policy) -> None:
    """:func:`gp_moments`' one-node forward and closed-form gradient against autograd of
    :func:`plain_moments`: the dynamics GP (E = 2, D = 3, full GP; gradients in the input
    mean and covariance) and policies (mean-of-GP, E = 1 and E = 2 with its cross pair;
    gradients in every input: mean, covariance, centres, weights, lengthscales)."""
    dyn = SEPosterior.from_model(dyn_model)
    for post, m0, S0 in (
        (dyn, torch.tensor([0.4, 0.5, 0.6], dtype=DT), random_cov(3, 0.1, seed=21)),
        (policy, torch.tensor([0.45, 0.55], dtype=DT), random_cov(2, 0.2, seed=22)),
        (two_output_policy(), torch.tensor([0.5, 0.3], dtype=DT), random_cov(2, 0.1, seed=26)),
    ):
        params = post.K_inv is None  # a full GP's data are constants (its K⁻¹ is given)
        leaves = [post.inputs, post.beta, post.lengthscales]
        outs = []
        for fn in (gp_moments, plain_moments):
            X, beta, ls = (t.detach().clone().requires_grad_(params) for t in leaves)
            p = SEPosterior(X, beta, ls, post.signal_var, post.K_inv, post.noise_var)
            m, S = m0.clone().requires_grad_(True), S0.clone().requires_grad_(True)
            M, V, C = fn(p, m, S)
            g = torch.randn(M.numel() + V.numel() + C.numel(), generator=gen(23), dtype=DT)
            loss = (torch.cat([M.reshape(-1), V.reshape(-1), C.reshape(-1)]) * g).sum()
            grads = torch.autograd.grad(loss, (m, S, X, beta, ls) if params else (m, S))
            grads = list(grads)
            grads[1] = 0.5 * (grads[1] + grads[1].T)  # the function of a symmetric S
            outs.append(([M, V, C], grads))
        for ours, ref in zip(outs[0][0] + outs[0][1], outs[1][0] + outs[1][1], strict=True):
            scale = float(ref.detach().abs().max())
            assert float((ours - ref).detach().abs().max()) <= 1e-7 * max(scale, 1.0)  # ~1e-9


def test_fused_moments_gradcheck() -> None:
    """``gradcheck`` (finite differences) of the fused node on a small random policy."""
    X = torch.rand(6, 2, generator=gen(24), dtype=DT)
    beta = torch.randn(1, 6, generator=gen(25), dtype=DT)
    ls = torch.tensor([[0.3, 0.5]], dtype=DT)

    def f(m, A, X, beta, ls):
        S = A @ A.T + 0.01 * torch.eye(2, dtype=DT)
        return gp_moments(SEPosterior(X, beta, ls, torch.ones(1, dtype=DT)), m, S)

    args = (torch.tensor([0.4, 0.6], dtype=DT), 0.2 * torch.eye(2, dtype=DT), X, beta, ls)
    assert torch.autograd.gradcheck(f, tuple(a.clone().requires_grad_(True) for a in args))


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


def test_gradients_flow_to_every_policy_parameter(dyn_data) -> None:
    cfg = PilcoConfig(
        0.0, 120.0, 0.0, 130.0, horizon=5, num_basis=20, init_centres="sobol", init_lengthscale=1.0
    )
    ctrl = learned(cfg, dyn_data)
    # a fixed smooth policy, so the check does not depend on the initialisation's draw
    theta = fixed_policy(ctrl.policy, seed=0, lengthscale=1.0).requires_grad_(True)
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
    cfg = PilcoConfig(
        0.0,
        120.0,
        0.0,
        130.0,
        horizon=15,
        num_basis=30,
        max_evals=30,
        init_centres="sobol",
        init_lengthscale=1.0,
    )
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


def test_failed_optimisation_keeps_the_previous_policy(dyn_data, monkeypatch) -> None:
    ctrl = learned(PilcoConfig(0.0, 120.0, 0.0, 130.0, horizon=3, num_basis=9), dyn_data)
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


def test_a_non_finite_cost_stops_the_search_and_says_so(dyn_data, monkeypatch, capsys) -> None:
    """A NaN cost at the third evaluation ends the optimisation there: status ``stopped``,
    the reason names the evaluation, one ``warning:`` line, the best policy seen is kept."""
    ctrl = learned(PilcoConfig(0.0, 120.0, 0.0, 130.0, horizon=4, num_basis=9), dyn_data)
    real, calls, seen = ctrl.objective, [0], []

    def flaky(theta, m0, S0, target):
        calls[0] += 1
        loss, J = real(theta, m0, S0, target)
        seen.append((float(loss.detach()), theta.detach().clone()))
        return (loss * math.nan, J) if calls[0] == 3 else (loss, J)

    monkeypatch.setattr(ctrl, "objective", flaky)
    result = ctrl.optimise(np.array([50.0, 40.0]), 60.0)
    assert result.status == "stopped" and result.evaluations == 3, result
    assert "evaluation 3: non-finite expected cost" in result.reason
    best_loss, best_theta = min(seen[:2], key=lambda p: p[0])
    assert torch.equal(ctrl.theta, best_theta)
    err = capsys.readouterr().err
    assert err.count("warning: PILCO policy search") == 1 and "evaluation 3" in err


@pytest.mark.slow
def test_the_policy_search_gives_the_same_bits_on_one_or_two_threads() -> None:
    """``controller.threads`` changes speed only: at the baseline's sizes (100 centres,
    30 steps; two line searches, 300 data points: above torch's grain size and above the
    size from which OpenBLAS splits a product, so two threads do split the kernels) the
    optimised policy is bit for bit the same on one and on two torch and BLAS threads, on
    the CPU at hand."""
    from threadpoolctl import threadpool_info

    data = noisy_transitions(300, seed=3)
    results = []
    before = torch.get_num_threads()
    blas_before = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
    for threads in (1, 2):
        cfg = PilcoConfig(0.0, 120.0, 0.0, 130.0, line_searches=2, threads=threads)
        ctrl = learned(cfg, data)  # (the fit runs on one thread either way)
        opt = ctrl.optimise(np.array([40.0, 30.0]), 70.0)
        assert torch.get_num_threads() == before  # the settings are restored after the search
        assert [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"] == (
            blas_before
        )
        results.append((ctrl.theta.clone(), opt.final_cost, opt.evaluations))
    assert torch.equal(results[0][0], results[1][0]) and results[0][1:] == results[1][1:]


def test_the_search_thread_count_is_a_fixed_positive_setting() -> None:
    assert PilcoConfig(0.0, 120.0, 0.0, 130.0).threads == 1
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ConfigError, match="controller.threads.*integer >= 1"):
            PilcoConfig(0.0, 120.0, 0.0, 130.0, threads=bad)


@pytest.mark.parametrize(("objective", "noise"), [("linear", False), ("log", True)])
def test_fused_policy_evaluation_matches_autograd_through_propagate(
    dyn_data, dyn_model, objective: str, noise: bool
) -> None:
    """The policy search's fused value and gradient (:mod:`pilco_value`) equal autograd
    through the torch moment matching (:meth:`PilcoController.predict_trajectory`), with and
    without the policy-input noise, for both objectives."""
    cfg = PilcoConfig(
        0.0,
        120.0,
        0.0,
        130.0,
        horizon=12,
        num_basis=25,
        objective=objective,
        policy_input_noise=noise,
        init_lengthscale=0.3,
        cost_width=0.05,
    )
    ctrl = learned(cfg, dyn_data)
    m0, S0 = ctrl.initial_distribution(np.array([40.0, 30.0]))
    target = 0.4
    theta = ctrl.theta.clone().requires_grad_(True)
    means, covs, costs = ctrl.predict_trajectory(theta, m0, S0, target)
    w2 = cfg.cost_width**2
    lq = torch.stack(
        [
            -0.5 * (m[0] - target) ** 2 / (w2 + S[0, 0]) - 0.5 * torch.log1p(S[0, 0] / w2)
            for m, S in zip(means, covs, strict=True)
        ]
    )
    ref = costs.sum() if objective == "linear" else -torch.logsumexp(lq, 0)
    (g_ref,) = torch.autograd.grad(ref, theta)
    theta2 = ctrl.theta.clone().requires_grad_(True)
    loss, J = ctrl.objective(theta2, m0, S0, target)
    loss.backward()
    # The two paths sum the same terms in different orders. Each step's second moment is a
    # sum of N terms W_ij Q_ij, W holding K⁻¹: its rounding is up to N eps Σ|W ⊙ Q|, which
    # cond(K) bounds relative to the moments, and H steps add up. So the tolerance is
    # H N cond(K) eps (1.3e-6 here). Either path alone moves by 3e-8 (value) and 1.4e-7
    # (gradient, of its largest entry) when the initial mean changes by a few ulps.
    # (dyn_model is fitted on dyn_data with the controller's options: the same model.)
    kappa = max(float(torch.linalg.cond(k)) for k in dyn_model.K_inv)
    tol = cfg.horizon * dyn_model.num_points * kappa * torch.finfo(DT).eps
    assert float(loss.detach()) == pytest.approx(float(ref.detach()), rel=tol)
    assert float(J.detach()) == pytest.approx(float(costs.sum().detach()), rel=tol)
    assert float((theta2.grad - g_ref).abs().max()) <= tol * float(g_ref.abs().max())


# ----------------------------------------------------------------------------- config
class Act:
    u_min, u_max, x_min, x_max = 0.0, 120.0, 0.0, 130.0


def test_builder_reads_the_config_section() -> None:
    section = {
        "name": "pilco",
        "horizon": 30,
        "num_basis": 100,
        "cost_width": 0.01,
        "max_evals": 9,
        "squash": "gsin",
        "seed": 3,
        "model": {"noise_floor": 1e-4, "first_iters": 60},
    }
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
    c, g = ctrl.config, ctrl.model.config
    assert (c.horizon, c.num_basis, c.cost_width, c.seed) == (30, 100, 0.01, 7)
    # pilco-matlab's settings (docs/baselines.md): minimize.m's budget, the grid policy, train.m's
    # effort and hypCurb weighting, no noise floor beyond a guard below what fits learn
    assert (c.line_searches, c.evals_per_line_search, c.eval_budget) == (75, 30, 2250)
    assert (c.init_centres, c.init_lengthscale, c.policy_input_noise) == ("grid", 0.15, False)
    assert (g.first_iters, g.refit_iters, g.curb_weight) == (300, 300, "total")
    assert g.hyper_points is None
    assert g.noise_floor <= 1e-6


def test_the_fast_variant_composes_through_hydra() -> None:
    """``controller=pilco_fast``: the faster, weaker settings over pilco.yaml's."""
    from pathlib import Path

    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    conf = Path(__file__).resolve().parents[1] / "conf"
    with initialize_config_dir(config_dir=str(conf), version_base=None):
        cfg = compose("config", overrides=["controller=pilco_fast"])
    section = OmegaConf.to_container(cfg, resolve=True)["controller"]
    ctrl = build_pilco(section, Act())
    c = ctrl.config
    assert ctrl.name == "pilco_fast" and c.eval_budget == 10 and c.init_centres == "sobol"
    assert (c.horizon, c.num_basis, c.cost_width) == (30, 100, 0.01)
    assert ctrl.model.config.noise_floor == 1e-4


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("horizon", 0),
        ("num_basis", 2.5),
        ("num_basis", 50),
        ("cost_width", -1.0),
        ("max_evals", 0),
        ("line_searches", 0),
        ("evals_per_line_search", 1.5),
        ("squash", "tanh"),
        ("init_state_std", 0.0),
        ("init_centres", "random"),
        ("objective", "cubic"),
        ("bogus", 1),
    ],
)
def test_builder_names_the_bad_key(key: str, value) -> None:
    with pytest.raises(ConfigError, match=f"controller.{key}"):
        build_pilco({"name": "pilco", key: value}, Act())
    with pytest.raises(ConfigError, match="controller.model.noise_floor"):
        build_pilco({"name": "pilco", "model": {"noise_floor": 0.0}}, Act())


def test_zz_report_relative_errors() -> None:
    """Print the largest relative Monte-Carlo errors of this module (``pytest -s``)."""
    for name, rel in sorted(RELATIVE.items()):
        print(f"{name:28s} {rel:.2e}")


def test_sobol_centres_do_not_depend_on_the_processs_default_dtype() -> None:
    """torch's SobolEngine keeps its first point in the default dtype: built under float32 it
    rounds the scrambled centres at ~1e-8. The policy's centres are the same float64 numbers
    whatever the default, and not all on a float32 grid."""
    pol = RBFPolicy(num_basis=10, nx=2, nu=1)
    previous = torch.get_default_dtype()
    try:
        torch.set_default_dtype(torch.float32)
        in32 = pol.initial(seed=3, lengthscale=0.15)
        torch.set_default_dtype(torch.float64)
        in64 = pol.initial(seed=3, lengthscale=0.15)
    finally:
        torch.set_default_dtype(previous)
    assert torch.get_default_dtype() == previous
    assert in32.dtype == in64.dtype == torch.float64
    assert torch.equal(in32, in64)
    centres = in64[: 10 * 2]
    assert not torch.equal(centres, centres.float().double())  # float64 bits beyond float32's


def test_the_policy_weights_closed_form_gradient_passes_gradcheck() -> None:
    """``β = K⁻¹ y`` and its closed-form gradient (:class:`OneThreadWeights`) against finite
    differences, through a symmetric ``K(A) = A Aᵀ + I`` (the gradient is the symmetric one)."""
    from pmoloc.models.moments.weights import OneThreadWeights

    g = gen(5)
    A = torch.randn(6, 6, generator=g, dtype=DT, requires_grad=True)
    y = torch.randn(6, 1, generator=g, dtype=DT, requires_grad=True)

    def weights(A, y):
        return OneThreadWeights.apply(A @ A.T + torch.eye(6, dtype=DT), y)[0]

    assert torch.autograd.gradcheck(weights, (A, y))
