"""The no-learning arm (``loop.learn=false``) and the steady-state error of a step.

A frozen run learns once, on the initial data, and acts with that model to the end; the same
seed gives it the same initial data and plant noise as the learning run, so the two differ
only in what online learning changed. The steady-state error is checked against closed-form
values on synthetic responses.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from test_configs import CONF_DIR

from pmoloc.config.build import build_experiment
from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController
from pmoloc.errors import ConfigError
from pmoloc.loop import LoopConfig, run_closed_loop
from pmoloc.metrics import STEADY_WINDOW_S, StepInfo, steady_state_error, summarize
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim
from pmoloc.references import Steps
from pmoloc.tracking.summary import iteration_row

EPS = np.finfo(float).eps
DT = 0.1


# ---------------------------------------------------------------- steady-state error
def test_steady_state_error_of_a_settled_offset_is_the_offset() -> None:
    """θ = r − c after a first-order transient that has died out long before the last second:
    the error there is c (a difference of two numbers of size r: exact to a few ulp of r)."""
    r, c, tau = 80.0, 3.0, 0.1
    t = DT * np.arange(1, 31)
    theta = (r - c) - (r - c - 10.0) * np.exp(-t / tau)  # from 10° toward r − c
    got = steady_state_error(r, theta, DT)
    # the transient in the last second is at most (r − c − 10) e^{−2.1/0.1} ≈ 5e-8°
    transient = (r - c - 10.0) * np.mean(np.exp(-t[-10:] / tau))
    assert got == pytest.approx(c + transient, abs=8 * EPS * r)
    assert transient < 1e-7


def test_steady_state_error_averages_exactly_the_last_second() -> None:
    """A slow exponential: the mean over the last 10 samples has a closed form, a geometric
    sum; an error just before the window does not count, one inside it does."""
    r, a, tau = 60.0, 20.0, 1.0
    t = DT * np.arange(1, 31)
    theta = r - a * np.exp(-t / tau)
    q = math.exp(-DT / tau)
    closed = a * math.exp(-t[-10] / tau) * (1 - q**10) / (1 - q) / 10  # Σ_{k<10} a e^{-t_k/τ}
    # ten terms of size ≤ a summed and divided: the rounding is a few ulp of a
    assert steady_state_error(r, theta, DT) == pytest.approx(closed, abs=16 * EPS * a)
    assert STEADY_WINDOW_S == 1.0
    flat = np.full(30, r)
    before = flat.copy()
    before[-11] = r + 50.0  # 1.1 s before the end: outside the window
    inside = flat.copy()
    inside[-10] = r + 50.0  # 1.0 s before the end: the window's first sample
    assert steady_state_error(r, before, DT) == 0.0
    assert steady_state_error(r, inside, DT) == pytest.approx(5.0, abs=8 * EPS * r)
    # the whole-iteration RMS would mix the transient in: not the same quantity
    assert steady_state_error(r, theta, DT) < 0.5 * np.sqrt(np.mean((r - theta) ** 2))


def test_steady_state_error_is_undefined_for_a_varying_segment_and_checks_its_input() -> None:
    t = DT * np.arange(1, 31)
    sine = 50 + 10 * np.sin(t)
    assert math.isnan(steady_state_error(sine, sine + 1.0, DT))
    short = np.array([10.0, 11.0, 12.0])  # shorter than the window: all of it
    assert steady_state_error(12.0, short, DT) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="dt"):
        steady_state_error(10.0, short, 0.0)
    with pytest.raises(ValueError, match="window_s"):
        steady_state_error(10.0, short, DT, window_s=-1.0)
    with pytest.raises(ValueError, match="equal length"):
        steady_state_error([1.0, 2.0], short, DT)


def test_the_run_mean_of_steady_state_errors_leaves_out_iterations_without_one() -> None:
    m = summarize(
        [1.0, 2.0, 3.0], [0.1, 0.1, 0.1], 0.01, StepInfo(), 0.0, 0.0, [1.0, math.nan, 2.0]
    )
    assert m.mean_steady_state_error == 1.5
    assert math.isnan(summarize([1.0], [0.1], 0.01, StepInfo(), 0.0, 0.0).mean_steady_state_error)
    with pytest.raises(ValueError, match="one value per iteration"):
        summarize([1.0, 2.0], [0.1, 0.1], 0.01, StepInfo(), 0.0, 0.0, [1.0])


# ---------------------------------------------------------------- loop.learn
N_INIT = 30
SEGMENTS = Steps([40.0, 90.0, 60.0], 1.0).segments(DT)  # three steps of 10 samples


def run(learn: bool, seed: int = 0, online: bool = False):
    """A short closed loop on sim A; returns the result and, per iteration, the model the
    controller acted with (its identity and its number of data points)."""
    u_max, x_max = 120.0, 130.0
    cfg = PmolocConfig(0.0, u_max, 0.0, x_max, num_candidates=120, online_updates=online)
    ctrl = PmolocController(cfg)
    seen: list[tuple[object, int]] = []  # the models themselves: an id may be reused
    loop = LoopConfig(num_init_samples=N_INIT, init_high=u_max, seed=seed, learn=learn)
    res = run_closed_loop(
        SoftActuatorSim(ACTUATORS["A"], seed=seed),
        ctrl,
        SEGMENTS,
        loop,
        callbacks=[lambda r: seen.append((ctrl.model, ctrl.model.num_points))],
    )
    assert res.status == "FINISHED", res.reason
    return res, seen, ctrl


def test_a_frozen_run_never_changes_its_model() -> None:
    """loop.learn=false: one model, fitted on the N initial samples, acts in every iteration
    (never refitted, never given a new point); the learning run refits on all data each time."""
    _, frozen, ctrl = run(learn=False)
    assert all(m is ctrl.model for m, _ in frozen)
    assert [n for _, n in frozen] == [N_INIT] * len(SEGMENTS)
    _, learning, _ = run(learn=True)
    assert len({id(m) for m, _ in learning}) == len(SEGMENTS)  # a new model every iteration
    assert [n for _, n in learning] == [N_INIT + 10 * i for i in range(len(SEGMENTS))]


def test_a_frozen_run_shares_the_learning_runs_data_and_noise_until_learning_differs() -> None:
    """Same seed: the same initial data and, before any online update (iteration 0, both on
    the model of the initial data), the very same samples; after it they part."""
    a, _, _ = run(learn=True)
    b, _, _ = run(learn=False)
    sa, sb = (np.array(r.timeseries.rows) for r in (a, b))
    first = N_INIT + 10  # the initial data and iteration 0
    np.testing.assert_array_equal(sa[:first], sb[:first])
    assert a.iterations[0].tracking_error == b.iterations[0].tracking_error
    assert not np.array_equal(sa[first:], sb[first:])


def test_a_frozen_loop_refuses_a_controller_that_updates_online() -> None:
    plant = SoftActuatorSim(ACTUATORS["A"], seed=0)
    cfg = PmolocConfig(0.0, 120.0, 0.0, 130.0, online_updates=True)
    with pytest.raises(ConfigError) as excinfo:
        run_closed_loop(plant, PmolocController(cfg), SEGMENTS, LoopConfig(learn=False))
    assert excinfo.value.key == "loop.learn"


def compose_resolved(overrides: list[str]) -> dict:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides)
    return OmegaConf.to_container(cfg, resolve=True)


@pytest.mark.parametrize("value", ["maybe", "1", "0", "null"])
def test_loop_learn_must_be_a_boolean(value: str) -> None:
    """Through Hydra's composition and the factory, as run.py builds: one ConfigError
    naming the key."""
    with pytest.raises(ConfigError) as excinfo:
        build_experiment(compose_resolved([f"loop.learn={value}"]))
    assert excinfo.value.key == "loop.learn"
    assert build_experiment(compose_resolved(["loop.learn=false"])).loop.learn is False
    assert build_experiment(compose_resolved([])).loop.learn is True


def test_every_iteration_row_has_its_steady_state_error() -> None:
    res, _, _ = run(learn=True)
    for it in res.iterations:
        row = iteration_row(it)
        assert row["steady_state_error"] == it.steady_state_error
        assert math.isfinite(it.steady_state_error)
    ss = [it.steady_state_error for it in res.iterations]
    assert res.metrics.mean_steady_state_error == pytest.approx(np.mean(ss), rel=4 * EPS)
