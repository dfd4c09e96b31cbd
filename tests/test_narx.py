"""The history-aware (NARX) GP model, ``controller.model.history: k`` (``GPConfig.history``).

With ``k > 0`` the GP's input is ``[x_t, x_{t-1}, u_{t-1}, …, x_{t-k}, u_{t-k}, u_t]``: these
tests check that ``k = 0`` is the plain model bit for bit, that the lags let the model predict
a plant with memory, that the decision cache stays exact, that lags are built right at
trajectory breaks (in the data and in the controller's buffer), that bad values are refused
naming the key, and that a smoke run with ``history=2`` finishes with finite metrics.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from shared import new_store

from pmoloc.analysis import diagnostics as D
from pmoloc.config.build import Actuator
from pmoloc.config.builders.pmoloc import build_pmoloc
from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController
from pmoloc.errors import ConfigError, ModelError
from pmoloc.loop import LoopConfig, run_closed_loop
from pmoloc.models.gp import GPConfig, GPDynamicsModel, lag_features
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim
from pmoloc.references import Steps

ACT_A = Actuator("A", u_min=0.0, u_max=120.0, x_min=0.0, x_max=130.0)
RTOL = 1e-8


def pmoloc_a(history: int | None = None, **kw) -> PmolocController:
    model = None if history is None else GPConfig(history=history)
    return PmolocController(PmolocConfig(u_min=0, u_max=120, x_min=0, x_max=130, **kw), model)


def short_run(controller, seed: int = 0, refs=(40, 90, 60)):
    plant = SoftActuatorSim(ACTUATORS["A"], seed=seed)
    loop = LoopConfig(num_init_samples=40, init_high=120.0, seed=seed)
    return run_closed_loop(plant, controller, Steps(list(refs), 3.0).segments(0.1), loop)


def memory_plant(n: int, seed: int, noise: float = 0.05):
    """A plant whose output depends on its past input: ``θ' = 0.6 θ + 0.1 u_t + 0.3 u_{t-1}``
    (deg, at rest ``θ = u``) and a pressure that follows the command one step late,
    ``p' = 0.5 p + 0.5 u_{t-1}``; commands uniform on [0, 120] kPa, one trajectory of ``n``
    transitions starting at rest under its first command."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(0.0, 120.0, n)
    X, Y = np.empty((n, 2)), np.empty((n, 2))
    x, u_prev = np.array([u[0], u[0]]), u[0]
    for t in range(n):
        y = np.array([0.6 * x[0] + 0.1 * u[t] + 0.3 * u_prev, 0.5 * x[1] + 0.5 * u_prev])
        y = y + noise * rng.standard_normal(2)
        X[t], Y[t] = x, y
        x, u_prev = y, u[t]
    return X, u[:, None], Y


# ---------------------------------------------------------------- (a) history 0 is the plain model
def test_history_zero_decides_bit_for_bit_as_without_the_key() -> None:
    section = {"name": "pmoloc", "num_candidates": 120, "seed": 0, "model": {"max_points": 1000}}
    plain = build_pmoloc(section, ACT_A)
    zero = build_pmoloc({**section, "model": {"max_points": 1000, "history": 0}}, ACT_A)
    assert zero.model.config == plain.model.config and zero.model.D == 3
    runs = [short_run(c) for c in (plain, zero)]
    for res in runs:
        assert res.status == "FINISHED", res.reason
    a, b = (r.timeseries.as_arrays() for r in runs)
    for col in ("u", "u_opt", "v", "angle", "pressure"):
        np.testing.assert_array_equal(a[col], b[col], err_msg=col)
    for r1, r2 in zip(*(r.iterations for r in runs), strict=True):
        assert r1.model_scores == r2.model_scores  # exactly
    np.testing.assert_array_equal(plain.model.chol.numpy(), zero.model.chol.numpy())


def test_history_zero_model_input_is_state_and_control() -> None:
    model = GPDynamicsModel.for_actuator(0, 120, 0, 130)
    X, U, Y = memory_plant(20, 0)
    assert model.ns == 2 and model.augment(X, U, Y) is X
    np.testing.assert_array_equal(
        model.normalise_inputs(X, U), np.hstack([X / [130.0, 120.0], U / 120.0])
    )


# ---------------------------------------------------------------- (b) a plant with memory
def one_step_rmse(history: int) -> float:
    X, U, Y = memory_plant(500, seed=3)
    n_train = 250
    model = GPDynamicsModel.for_actuator(0, 120, 0, 130, GPConfig(history=history))
    model.fit(X[:n_train], U[:n_train], Y[:n_train])
    # held-out: the rest of the trajectory, its lags reaching into the training rows
    mean, _ = D.predict_transitions(model, X, U, Y, start=n_train)
    return float(np.sqrt(np.mean((mean[:, 0] - Y[n_train:, 0]) ** 2)))


def test_history_one_predicts_a_plant_with_memory_several_times_better() -> None:
    rmse0, rmse1 = one_step_rmse(0), one_step_rmse(1)
    # u_{t-1} moves the angle by 0.3 * (0..120) deg: invisible without history
    assert rmse0 > 3.0, rmse0
    assert rmse1 < 1.0, rmse1
    assert rmse0 / rmse1 > 10.0, (rmse0, rmse1)


def test_history_improves_the_logged_model_scores_on_sim_a() -> None:
    """The simulator's hysteresis and creep: the NARX model's held-out angle RMSE is lower."""
    res0, res2 = short_run(pmoloc_a()), short_run(pmoloc_a(history=2))
    rmse = [
        np.mean([r.model_scores["model_rmse_deg"] for r in res.iterations]) for res in (res0, res2)
    ]
    assert rmse[1] < rmse[0], rmse


# ---------------------------------------------------------------- (c) exact decisions
@pytest.mark.parametrize("candidates", ["grid", "random"])
def test_decision_cache_is_exact_with_history(candidates: str) -> None:
    X, U, Y = memory_plant(300, seed=1)
    model = GPDynamicsModel.for_actuator(0, 120, 0, 130, GPConfig(history=2))
    model.fit(X, U, Y)
    assert model.D == 9 and model.ns == 8
    grid = np.linspace(0, 120, 120)[:, None]
    model.prepare_candidates(grid if candidates == "grid" else None)
    rng = np.random.default_rng(0)
    S = model.augment(X, U, Y)
    for append in (False, True):
        if append:  # online updates: appended points enter through their block
            Xn, Un, Yn = memory_plant(5, seed=9)
            Sn = lag_features(Xn, Un, Yn, 2)
            assert all(model.append(s, u, y) for s, u, y in zip(Sn, Un, Yn, strict=True))
        for s in [S[i] for i in rng.choice(len(S), 4, replace=False)]:
            Uc = grid if candidates == "grid" else rng.uniform(0, 120, (120, 1))
            assert model.decisions.path(0, len(Uc)) == "expansion"
            m1, v1 = model.predict_at_state(s, Uc, (0, 1))
            Z = model.normalise_inputs(np.broadcast_to(s, (len(Uc), model.ns)), Uc)
            m2, v2 = model.predict_normalised(Z, (0, 1))
            assert (np.abs(m1 - m2).max(0) / np.abs(m2).max(0)).max() < RTOL
            assert (np.abs(v1 - v2) / v2).max() < RTOL
            # and the physical-unit predict of one state equals its M-state form
            p1 = model.predict(s, Uc)
            p2 = model.predict(np.broadcast_to(s, (len(Uc), model.ns)), Uc)
            np.testing.assert_allclose(p1[0], p2[0], rtol=1e-9, atol=1e-9)


def test_normalisation_uses_the_physical_ranges() -> None:
    model = GPDynamicsModel.for_actuator(0, 120, 10, 140, GPConfig(history=2))
    s = np.array([75.0, 60.0, 10.0, 0.0, 120.0, 140.0, 120.0, 30.0])
    z = model.normalise_inputs(s[None], np.array([[90.0]]))[0]
    np.testing.assert_allclose(z, [0.5, 0.5, 0.0, 0.0, 1.0, 1.0, 1.0, 0.25, 0.75], rtol=0, atol=0)


def test_a_state_without_lags_is_refused_by_a_history_model() -> None:
    X, U, Y = memory_plant(40, seed=0)
    model = GPDynamicsModel.for_actuator(0, 120, 0, 130, GPConfig(history=1))
    model.fit(X, U, Y)
    with pytest.raises(ModelError, match="history 1"):
        model.predict(X[0], U[:3])
    with pytest.raises(ModelError, match="history 1"):
        model.append(X[0], U[0], Y[0])


# ---------------------------------------------------------------- (d) lags at breaks
def test_lag_features_follow_trajectories_and_pad_at_their_start() -> None:
    # rows 0-2 one trajectory, row 3 starts another (X[3] != Y[2]), row 4 continues it
    X = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [9.0, 9.0], [10.0, 10.0]])
    U = np.array([[100.0], [101.0], [102.0], [109.0], [110.0]])
    Y = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0], [10.0, 10.0], [11.0, 11.0]])
    S = lag_features(X, U, Y, 2)
    expected = [  # [x_t, x_{t-1}, u_{t-1}, x_{t-2}, u_{t-2}]
        [0, 0, 0, 0, 100, 0, 0, 100],  # first row: its own state and command
        [1, 1, 0, 0, 100, 0, 0, 100],  # lag 2 before the start: the first row repeated
        [2, 2, 1, 1, 101, 0, 0, 100],
        [9, 9, 9, 9, 109, 9, 9, 109],  # a break: a new start
        [10, 10, 9, 9, 109, 9, 9, 109],
    ]
    np.testing.assert_array_equal(S, expected)
    np.testing.assert_array_equal(lag_features(X, U, Y, 0), X)
    # a window starting later gives the same lags for rows whose lags it holds
    np.testing.assert_array_equal(lag_features(X[1:], U[1:], Y[1:], 1)[1:], S[2:, :5])


@pytest.mark.parametrize("background", [False, True])
def test_the_controller_buffer_gives_the_lags_of_the_training_data(background: bool) -> None:
    """In the closed loop each transition's model state (the decision's, and the online
    update's) equals the row the next fit trains on: the buffer starts from the initial data,
    continues across iterations, and takes in the commands held while the first model is
    learned in the background."""
    ctrl = pmoloc_a(history=2, online_updates=True)
    used, appended = [], []
    observe = ctrl.observe

    def recording(x, u, y):
        s, model = ctrl.decision_state, ctrl.model  # s: None for a step act did not make
        size = model.num_points
        observe(x, u, y)
        used.append(np.full(8, np.nan) if s is None else s)
        grew = model.hypers is not None and model.num_points == size + 1
        appended.append(model.block.Z[-1].numpy() if grew else np.full(9, np.nan))

    ctrl.observe = recording
    plant = SoftActuatorSim(ACTUATORS["A"], seed=0)
    loop = LoopConfig(num_init_samples=40, init_high=120.0, seed=0, background_learning=background)
    res = run_closed_loop(plant, ctrl, Steps([40, 90, 60], 3.0).segments(0.1), loop)
    assert res.status == "FINISHED", res.reason
    ts = res.timeseries.as_arrays()
    states = np.column_stack([ts["angle"], ts["pressure"]])
    X = states[:-1]  # the state before step m (m >= 1)
    U, Y = ts["u"][1:, None], states[1:]
    # row 0's state is the reset state (not in the series): compare the loop's rows only
    S = lag_features(X, U, Y, 2)[39:]
    used = np.array(used)
    acted = ~np.isnan(used[:, 0])
    # held while the first model is learned in the background: (at most) the first iteration
    assert acted.sum() >= len(S) - (30 if background else 0)
    np.testing.assert_array_equal(used[acted], S[acted])
    # the online updates: the rows the posterior took in are those rows as well
    appended = np.array(appended)
    online = ~np.isnan(appended[:, 0])
    # every decision's row, but in the background a model swapped in between the wrapper's
    # look and the update takes the row (by replay) unseen here: at most one row a learn
    assert online.sum() >= acted.sum() - (len(res.iterations) if background else 0)
    np.testing.assert_array_equal(appended[online], ctrl.model.normalise_inputs(S, U[39:])[online])
    # the posterior (fitted, then online updates) holds the inputs of a fit on all data
    Zp = ctrl.model.train_inputs.numpy()
    assert len(Zp) == res.iterations[-1].num_data
    np.testing.assert_array_equal(Zp[40:], ctrl.model.normalise_inputs(S, U[39:]))


def test_the_data_budget_works_on_the_longer_inputs() -> None:
    X, U, Y = memory_plant(400, seed=4)
    model = GPDynamicsModel.for_actuator(
        0, 120, 0, 130, GPConfig(history=2, max_points=100, hyper_points=40)
    )
    model.fit(X[:300], U[:300], Y[:300])
    assert model.num_points == 100 and model.train_inputs.shape == (100, 9)
    archive = model.budget.archive
    model.fit(X, U, Y)  # streaming: last fit's kept rows compete again
    assert model.num_points == 100 and model.budget.archive[0] > archive[0]
    S = model.augment(X, U, Y)
    Z = model.normalise_inputs(S, U)
    kept = model.train_inputs.numpy()
    assert all((np.abs(Z - z).max(1) == 0).any() for z in kept)  # rows of the feature matrix
    mean, _ = D.predict_transitions(model, X, U, Y, start=300)
    assert np.sqrt(np.mean((mean[:, 0] - Y[300:, 0]) ** 2)) < 1.0


def test_a_state_off_the_trajectory_starts_a_new_one() -> None:
    ctrl = pmoloc_a(history=2)
    X, U, Y = memory_plant(60, seed=2)
    ctrl.learn(X, U, Y)  # seeds the buffer from the data's end
    s = ctrl.model_state(Y[-1])
    np.testing.assert_array_equal(s, np.concatenate([Y[-1], X[-1], U[-1], X[-2], U[-2]]))
    d = ctrl.act(Y[-1], 60.0)
    ctrl.observe(Y[-1], d.u, Y[-1] + 1.0)
    far = np.array([5.0, 7.0])  # not the observed next state: a trajectory break
    d2 = ctrl.act(far, 60.0)
    np.testing.assert_array_equal(ctrl.decision_state, [5, 7, 5, 7, d2.u, 5, 7, d2.u])
    assert 0.0 <= d2.u <= 120.0 and math.isfinite(d2.expected_cost)
    # the next decision continues the new trajectory
    ctrl.act(np.array([6.0, 8.0]), 60.0)
    np.testing.assert_array_equal(ctrl.decision_state[:5], [6, 8, 5, 7, d2.u])


# ---------------------------------------------------------------- (e) bad values
@pytest.mark.parametrize("bad", [-1, 6, 1.5, True, "2", None])
def test_bad_history_is_a_config_error_naming_the_key(bad) -> None:
    with pytest.raises(ConfigError) as err:
        build_pmoloc({"name": "pmoloc", "model": {"history": bad}}, ACT_A)
    assert err.value.key == "controller.model.history"
    if not isinstance(bad, str | type(None)):
        with pytest.raises(ConfigError) as err:
            GPConfig(history=bad)
        assert err.value.key == "controller.model.history"


def test_history_is_coerced_to_an_int() -> None:
    assert GPConfig(history=2.0).history == 2 and type(GPConfig(history=2.0).history) is int


# ---------------------------------------------------------------- (f) a smoke run
def test_smoke_run_with_history_two_finishes_with_finite_metrics(tmp_path: Path) -> None:
    from experiments.runner import compose_run
    from pmoloc.runner import run_experiment

    uri = new_store(tmp_path / "mlflow.db")
    cfg = compose_run(["smoke=true", "controller.model.history=2", f"mlflow.tracking_uri={uri}"])
    assert cfg["controller"]["model"]["history"] == 2
    outcome = run_experiment(cfg, tmp_path / "out")
    assert outcome.result.status == "FINISHED", outcome.result.reason
    assert outcome.config["controller"]["model"]["history"] == 2
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["iterations"]
    for it in summary["iterations"]:
        for name in ("tracking_error", *D.METRICS):
            assert math.isfinite(it[name]), (name, it)
    assert math.isfinite(summary["model_nlpd_mean"])


def test_commands_held_before_the_first_model_stay_in_front_of_the_seeded_lags() -> None:
    """Background learning of the first model: the loop holds the last command, ``observe``
    takes the transitions in; the first ``learn`` puts the data's end behind them."""
    X, U, Y = memory_plant(60, seed=2)
    ctrl = pmoloc_a(history=2)
    y_held = Y[-1] + 0.5
    ctrl.observe(Y[-1], 77.0, y_held)  # held while learning: continues the data
    ctrl.learn(X, U, Y)
    np.testing.assert_array_equal(
        ctrl.model_state(y_held), np.concatenate([y_held, Y[-1], [77.0], X[-1], U[-1]])
    )


def test_pilco_refuses_a_model_with_history() -> None:
    from pmoloc.config.builders.pilco import build_pilco

    with pytest.raises(ConfigError) as err:
        build_pilco({"name": "pilco", "model": {"history": 1}}, ACT_A)
    assert err.value.key == "controller.model.history"
