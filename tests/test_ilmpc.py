"""Tests of the ILMPC baseline (a reconstruction, docs/baselines.md): ARX fit, exact QP, the P-type
learning law, constraints in closed loop, config validation."""

from __future__ import annotations

import itertools
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from pmoloc.controllers.ilmpc import (
    LABEL,
    IlmpcConfig,
    IlmpcController,
    build_ilmpc,
    fit_arx,
    solve_qp,
)
from pmoloc.errors import ConfigError, ModelError
from pmoloc.loop import LoopConfig, run_closed_loop
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim
from pmoloc.references import Steps
from pmoloc.types import Controller

CONF_DIR = Path(__file__).resolve().parents[1] / "conf"
ACT_A = SimpleNamespace(u_min=0.0, u_max=120.0, x_min=0.0, x_max=130.0)


def controller(**kw) -> IlmpcController:
    return IlmpcController(IlmpcConfig(u_min=0.0, u_max=120.0, x_min=0.0, x_max=130.0, **kw))


def run_sim(ctrl: IlmpcController, values: list[float], duration: float = 3.0):
    plant = SoftActuatorSim(ACTUATORS["A"], seed=0)
    loop = LoopConfig(num_init_samples=120, init_high=120.0)
    res = run_closed_loop(plant, ctrl, Steps(values, duration).segments(0.1), loop)
    assert res.status == "FINISHED", res.reason
    return res, np.array([r.tracking_error for r in res.iterations])


# ---------------------------------------------------------------- model
def test_fit_arx_recovers_a_first_order_system() -> None:
    rng = np.random.default_rng(0)
    a, b, d = 0.6, 0.5, 2.0
    u = rng.uniform(0.0, 100.0, 400)
    theta = np.zeros(401)
    for k in range(400):
        theta[k + 1] = a * theta[k] + b * u[k] + d + 0.05 * rng.standard_normal()
    m = fit_arx(theta[:-1], u, theta[1:])
    assert m.a == pytest.approx(a, abs=2e-3)
    assert m.b == pytest.approx(b, abs=2e-3)
    assert m.d == pytest.approx(d, abs=0.05)


def test_fit_arx_rejects_unexciting_data() -> None:
    with pytest.raises(ModelError, match="rank"):
        fit_arx(np.arange(10.0), np.full(10, 5.0), np.arange(1.0, 11.0))
    with pytest.raises(ModelError, match="b > 0"):
        u = np.linspace(0, 10, 20)
        fit_arx(np.sin(u), u, 0.5 * np.sin(u) - 0.3 * u + 1.0)


# ---------------------------------------------------------------- QP
def random_qp(seed: int, n: int = 3):
    """A well-conditioned QP with the controller's box + rate constraints, optimum outside."""
    rng = np.random.default_rng(seed)
    L = rng.standard_normal((n, n))
    H = L @ L.T + 0.5 * np.eye(n)
    f = -H @ rng.uniform(-3.0, 3.0, n)  # unconstrained optimum mostly outside the box
    D = np.eye(n) - np.eye(n, k=-1)
    A = np.vstack([np.eye(n), -np.eye(n), D, -D])
    b = np.concatenate([np.full(n, 1.0), np.full(n, 1.0), np.full(n, 0.6), np.full(n, 0.6)])
    b[n] = 0.2  # z_0 >= -0.2, so the rate bound from z_{-1} = 0 is tighter on one side
    return H, f, A, b


def enumerate_qp(H, f, A, b):
    """Reference solution: every active set of size <= n, feasible minimiser of the lowest cost."""
    n, best, best_cost = len(f), None, np.inf
    for m in range(n + 1):
        for act in itertools.combinations(range(len(b)), m):
            Aw = A[list(act)]
            kkt = np.block([[H, Aw.T], [Aw, np.zeros((m, m))]])
            if np.linalg.matrix_rank(kkt) < n + m:
                continue
            z = np.linalg.solve(kkt, np.concatenate([-f, b[list(act)]]))[:n]
            cost = 0.5 * z @ H @ z + f @ z
            if np.all(A @ z <= b + 1e-9) and cost < best_cost:
                best, best_cost = z, cost
    return best


@pytest.mark.parametrize("seed", range(8))
def test_qp_solution_is_feasible_and_exact(seed: int) -> None:
    H, f, A, b = random_qp(seed)
    z = solve_qp(H, f, A, b, np.zeros(3))
    assert np.all(A @ z <= b + 1e-9)
    np.testing.assert_allclose(z, enumerate_qp(H, f, A, b), atol=1e-8)


def test_qp_matches_a_brute_force_grid_search() -> None:
    H, f, A, b = random_qp(3)
    h = 0.02
    g = np.arange(-1.0, 1.0 + h / 2, h)
    Z = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    Z = Z[np.all(Z @ A.T <= b + 1e-12, axis=1)]
    cost = 0.5 * np.sum((Z @ H) * Z, axis=1) + Z @ f
    z_grid = Z[np.argmin(cost)]
    z = solve_qp(H, f, A, b, np.zeros(3))
    assert 0.5 * z @ H @ z + f @ z <= cost.min() + 1e-12
    np.testing.assert_allclose(z, z_grid, atol=2 * h)
    assert np.sum(np.abs(A @ z - b) < 1e-9) >= 1  # the case has active constraints


def learned(ctrl: IlmpcController, a: float = 0.3, b: float = 0.8, d: float = 0.0):
    """Fit ``ctrl`` on noise-free data of ``θ(k+1) = a θ(k) + b u(k) + d``."""
    rng = np.random.default_rng(1)
    th, u = rng.uniform(0, 100, 50), rng.uniform(0, 100, 50)
    ctrl.learn(np.c_[th, u], u[:, None], np.c_[a * th + b * u + d, u])
    return ctrl


def test_prediction_matches_simulating_the_model() -> None:
    ctrl = learned(controller(horizon=6, control_horizon=3), d=1.5)
    rng = np.random.default_rng(2)
    ff, z = rng.uniform(-10, 10, 6), rng.uniform(0, 100, 3)
    F, G = ctrl.prediction_matrices(20.0, ff)
    th, expect = 20.0, []
    for i in range(6):
        th = 0.3 * th + 0.8 * (z[min(i, 2)] + ff[i]) + 1.5
        expect.append(th)
    np.testing.assert_allclose(F + G @ z, expect, atol=1e-9)


def test_one_step_mpc_without_move_penalty_is_deadbeat() -> None:
    ctrl = learned(controller(horizon=1, control_horizon=1, du_weight=0.0, resolution=0.0), d=2.0)
    d = ctrl.act(np.array([30.0, 0.0]), 70.0)
    assert d.u == pytest.approx((70.0 - 0.3 * 30.0 - 2.0) / 0.8, abs=1e-6)
    assert d.v == 0.0 and d.u_opt == pytest.approx(d.u)


# ---------------------------------------------------------------- learning law
@pytest.mark.parametrize("delay", [1, 2])
def test_feedforward_follows_the_p_type_law_for_a_repeated_step(delay: int) -> None:
    """Scripted measurements; the same 50° step three times: ``u_ff`` grows by
    ``K_ff γ e_j(k+δ)``, ``e_j(m) = r(m−1) − θ_j(m)`` (below the anti-windup bound)."""
    ctrl = learned(controller(delay=delay))
    T, start, ffs, errs = 8, 0.0, [], []
    for _ in range(3):
        ref = np.full(T, start + 50.0)
        ctrl.begin_iteration(ref)
        angles = start + 50.0 * (1.0 - np.exp(-np.arange(T + 1) / 0.7))  # θ(0..T)
        for k in range(T):
            ctrl.act(np.array([angles[k], 0.0]), float(ref[k]))
            if k == 0:
                ffs.append(ctrl.feedforward)
        errs.append(ref - angles[1:])
        start = angles[-1]  # next segment starts here: the same step of 50°
    ctrl.begin_iteration(np.full(T, start + 50.0))
    ctrl.act(np.array([start, 0.0]), start + 50.0)
    ffs.append(ctrl.feedforward)
    np.testing.assert_allclose(ffs[0], 0.0)
    n = T - delay + 1
    for j in range(3):
        step = 10.0 * 0.1 * errs[j][delay - 1 : delay - 1 + n]
        np.testing.assert_allclose(ffs[j + 1][:n] - ffs[j][:n], step, atol=1e-12)


def test_learning_reduces_the_error_of_repeated_steps_on_the_sim() -> None:
    """Sim A, steps 40° / 90° repeated four times: the learned feed-forward lowers the error
    well below the first repeats and below the same MPC without learning (γ = 0)."""
    _, errors = run_sim(controller(), [40, 90] * 4)
    _, no_learning = run_sim(controller(learning_gain=0.0), [40, 90] * 4)
    assert errors[-2:].mean() < 0.5 * errors[:2].mean(), errors
    assert errors[-2:].mean() < 0.3 * no_learning[-2:].mean(), (errors, no_learning)
    assert errors[-1] < errors[1] and errors[-2] < errors[2], errors


# ---------------------------------------------------------------- constraints in closed loop
def test_commands_respect_bounds_rate_and_resolution() -> None:
    ctrl = controller(du_max=15.0)
    res, _ = run_sim(ctrl, [40, 110, 10], duration=2.0)
    ts = res.timeseries.as_arrays()
    u = ts["u"][119:]  # from the last of the 120 initial actions on
    assert u.min() >= 0.0 and u.max() <= 120.0
    np.testing.assert_array_equal(u, np.round(u))
    du = np.abs(np.diff(u))
    assert du.max() <= 15.0 + 1e-9
    assert du.max() == 15.0  # the bound is active on these steps
    np.testing.assert_allclose(ts["u"][120:], np.round(ts["u_opt"][120:] + ts["v"][120:]), atol=1)


# ---------------------------------------------------------------- config
def test_the_yaml_config_builds_with_the_paper_values() -> None:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["controller=ilmpc"])
    section = OmegaConf.to_container(cfg.controller, resolve=True)
    ctrl = build_ilmpc(section, ACT_A)
    assert isinstance(ctrl, Controller)
    assert ctrl.name == "ilmpc" and ctrl.label == LABEL == "ILMPC (reconstruction)"
    c = ctrl.config
    assert (c.learning_gain, c.feedforward_gain, c.delay) == (0.1, 10.0, 1)
    assert (c.horizon, c.control_horizon, c.du_max) == (10, 3, 120.0)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("learning_gain", -0.1),
        ("feedforward_gain", "ten"),
        ("delay", 1.5),
        ("delay", 0),
        ("horizon", True),
        ("control_horizon", 11),
        ("du_max", 0.0),
        ("du_weight", float("nan")),
        ("tracking_weight", 0.0),
        ("offset_gain", 1.5),
        ("fit_data", "some"),
        ("memory", 3),
        ("u_max", 200.0),
        ("unknown_option", 1.0),
    ],
)
def test_config_errors_name_the_key(key: str, value) -> None:
    with pytest.raises(ConfigError) as info:
        build_ilmpc({"name": "ilmpc", key: value}, ACT_A)
    assert info.value.key == f"controller.{key}"
    assert f"controller.{key}" in str(info.value)
