"""Closed-loop checks of Algorithm 1 on the simulator: learning, bookkeeping, failures."""

from __future__ import annotations

import time

import numpy as np
import pytest

from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController
from pmoloc.errors import PlantFault
from pmoloc.loop import LoopConfig, run_closed_loop
from pmoloc.models.gp import GPConfig
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim
from pmoloc.references import RandomSteps, Steps
from pmoloc.results import TIMESERIES_COLUMNS, Dataset

RANGES = {"A": (120.0, 130.0), "B": (150.0, 160.0), "C": (100.0, 160.0)}


def controller_for(name: str) -> PmolocController:
    u_max, x_max = RANGES[name]
    cfg = PmolocConfig(u_min=0.0, u_max=u_max, x_min=0.0, x_max=x_max, num_candidates=int(u_max))
    return PmolocController(cfg)


@pytest.mark.parametrize("name", ["A", "B", "C"])
def test_error_falls_as_the_model_learns_online(name: str) -> None:
    """Fig. 9e in small: 20 initial samples from the low 40 % of the pressure range, then
    alternating high and mid steps. The first high step is poorly predicted; online learning
    makes the last ones accurate. A claim about learning, not about one draw: it must hold in
    most of seeds 0-7 (at some seeds the low initial data already predict the first high step
    well, so a single seed can miss it)."""
    u_max, _ = RANGES[name]
    held = []
    for seed in range(8):
        plant = SoftActuatorSim(ACTUATORS[name], seed=seed)
        loop = LoopConfig(num_init_samples=20, init_low=0.0, init_high=0.4 * u_max, seed=seed)
        res = run_closed_loop(
            plant, controller_for(name), Steps([100, 50] * 3, 2.0).segments(0.1), loop
        )
        assert res.status == "FINISHED", res.reason
        e = np.array([r.tracking_error for r in res.iterations])
        rel = np.array([r.relative_error for r in res.iterations])
        held.append(
            bool(e[0] > 2.0 * e[-2:].min() and e[:2].mean() > 1.5 * e[-2:].mean())
            and bool(rel[-2:].max() < 0.06)
        )
    assert sum(held) >= 6, held


def test_default_protocol_on_a_converges_within_tolerance() -> None:
    """Table I on sim A: 120 random initial actions, 10 random steps; converges (ε = 1 %)
    and the mean tracking error is within the paper's real-robot figure, 3.59°."""
    plant = SoftActuatorSim(ACTUATORS["A"], seed=0)
    ref = RandomSteps(10, 3.0, 0.0, 130.0, seed=0)
    res = run_closed_loop(plant, controller_for("A"), ref.segments(0.1), LoopConfig(seed=0))
    assert res.status == "FINISHED", res.reason
    assert res.metrics.converged_iteration >= 0
    assert res.metrics.mean_tracking_error <= 3.59
    assert res.metrics.model_time_s > 0 and res.metrics.policy_time_s > 0


def test_bookkeeping_every_sample_is_kept() -> None:
    plant = SoftActuatorSim(ACTUATORS["A"], seed=3)
    loop = LoopConfig(num_init_samples=15, init_high=120.0, seed=3)
    res = run_closed_loop(plant, controller_for("A"), Steps([30, 60], 1.0).segments(0.1), loop)
    ts = res.timeseries.as_arrays()
    assert list(ts) == list(TIMESERIES_COLUMNS)
    assert len(ts["t"]) == 15 + 20
    assert (ts["iteration"][:15] == -1).all() and set(ts["iteration"][15:]) == {0, 1}
    assert np.all(np.diff(ts["t"]) > 0)
    assert [r.num_data for r in res.iterations] == [25, 35]
    # the command is the clipped, rounded sum of the optimiser's action and the virtual action
    it = ts["iteration"] >= 0
    u, u_opt, v = ts["u"][it], ts["u_opt"][it], ts["v"][it]
    np.testing.assert_allclose(u, np.clip(np.round(u_opt + v), 0, 120), atol=1e-9)
    assert (ts["late_ms"] == 0).all()  # a simulator is never late


class LatePlant(SoftActuatorSim):
    """The simulator reporting every third step late by 30 ms (a real-time plant's
    ``last_late_ms``)."""

    def __init__(self) -> None:
        super().__init__(ACTUATORS["A"], seed=0)
        self.count, self.last_late_ms = 0, 0.0

    def step(self, u: float) -> np.ndarray:
        self.count += 1
        self.last_late_ms = 30.0 if self.count % 3 == 0 else 0.0
        return super().step(u)


def test_a_late_step_shows_in_the_timeseries() -> None:
    loop = LoopConfig(num_init_samples=15, init_high=120.0)
    res = run_closed_loop(LatePlant(), controller_for("A"), Steps([40], 1.0).segments(0.1), loop)
    late = res.timeseries.as_arrays()["late_ms"]
    expected = [30.0 if k % 3 == 0 else 0.0 for k in range(1, 15 + 10 + 1)]
    np.testing.assert_array_equal(late, expected)  # init and tracking steps alike


class FailingPlant(SoftActuatorSim):
    """A simulator whose sensor dies after ``n`` steps."""

    def __init__(self, n: int) -> None:
        super().__init__(ACTUATORS["A"], seed=0)
        self.n, self.count, self.closed = n, 0, False

    def step(self, u: float) -> np.ndarray:
        self.count += 1
        if self.count > self.n:
            raise PlantFault("flex sensor returned NaN")
        return super().step(u)

    def close(self) -> None:
        self.closed = True


def test_a_plant_fault_ends_the_run_failed_with_every_sample_kept() -> None:
    plant = FailingPlant(n=30)
    loop = LoopConfig(num_init_samples=20, init_high=120.0)
    res = run_closed_loop(plant, controller_for("A"), Steps([40, 80], 3.0).segments(0.1), loop)
    assert res.status == "FAILED"
    assert "PlantFault" in res.reason and "NaN" in res.reason
    assert plant.closed
    assert len(res.timeseries.rows) == 30  # 20 init + 10 tracking samples before the fault
    assert res.iterations == []  # the first iteration never completed


def test_dataset_grows_past_its_capacity() -> None:
    d = Dataset(capacity=4)
    for k in range(10):
        d.append(np.array([k, 2 * k]), float(k), np.array([k + 1, 2 * k + 1]))
    X, U, Y = d.arrays()
    assert X.shape == (10, 2) and U.shape == (10, 1) and Y.shape == (10, 2)
    np.testing.assert_array_equal(U[:, 0], np.arange(10))
    np.testing.assert_array_equal(Y[:, 0], X[:, 0] + 1)


class SlowPlant(SoftActuatorSim):
    """The simulator taking 25 ms of wall time per step, like a (4x sped-up) real rig."""

    def step(self, u: float) -> np.ndarray:
        time.sleep(0.025)
        return super().step(u)


def test_background_learning_keeps_the_loop_running_and_tracks() -> None:
    """With ``background_learning`` the loop never waits for a fit: during the first fit the
    last initial command is held (u_opt NaN), later fits run while the old model acts."""
    plant = SlowPlant(ACTUATORS["A"], seed=0)
    loop = LoopConfig(num_init_samples=60, init_high=120.0, background_learning=True)
    segs = Steps([40, 90, 40, 90], 2.0).segments(0.1)
    res = run_closed_loop(plant, controller_for("A"), segs, loop)
    assert res.status == "FINISHED", res.reason
    ts = res.timeseries.as_arrays()
    assert len(ts["t"]) == 60 + 80  # one sample per period, none skipped
    first = ts["iteration"] == 0
    held = np.isnan(ts["u_opt"][first])
    assert held[0] and np.all(ts["u"][first][held] == ts["u"][59])  # the last init command
    n_held = int(held.sum())
    assert held[:n_held].all()  # a prefix: once the first model is there, it acts
    assert not np.isnan(ts["u_opt"][ts["iteration"] >= 1]).any()
    assert all(r.model_time_s > 0 for r in res.iterations)
    assert max(r.relative_error for r in res.iterations[1:]) < 0.1
    # the model learned for each iteration is scored at its end, the first one included
    assert all(r.model_scores and np.isfinite(r.model_scores["model_nlpd"]) for r in res.iterations)


class Watched:
    """A controller wrapper recording the model size at each decision."""

    def __init__(self, inner: PmolocController) -> None:
        self.inner, self.name, self.sizes = inner, inner.name, []

    @property
    def model(self):  # the model diagnostics find it here, as on the inner controller
        return self.inner.model

    @property
    def config(self):
        return self.inner.config

    def learn(self, X, U, Y) -> None:
        self.inner.learn(X, U, Y)

    def begin_iteration(self, ref) -> None:
        self.inner.begin_iteration(ref)

    def act(self, x, r):
        self.sizes.append(self.inner.model.num_points)
        return self.inner.act(x, r)

    def observe(self, x, u, y) -> None:
        self.inner.observe(x, u, y)


def test_online_updates_put_every_sample_in_the_model_at_once() -> None:
    """``online_updates``: each transition enters the posterior as it happens, so within an
    iteration the model holds all data so far; with background learning the samples observed
    during a fit are replayed into the new model. Tracking stays good either way."""
    u_max, x_max = RANGES["A"]
    cfg = PmolocConfig(u_min=0.0, u_max=u_max, x_min=0.0, x_max=x_max, online_updates=True)
    segs = Steps([40, 90, 40, 90], 2.0).segments(0.1)
    for background, plant in (
        (False, SoftActuatorSim(ACTUATORS["A"], seed=0)),
        (True, SlowPlant(ACTUATORS["A"], seed=0)),
    ):
        ctrl = Watched(PmolocController(cfg))
        loop = LoopConfig(num_init_samples=60, init_high=120.0, background_learning=background)
        res = run_closed_loop(plant, ctrl, segs, loop)
        assert res.status == "FINISHED", res.reason
        assert ctrl.inner.model.num_points == 60 + 80  # every sample, none lost to the swaps
        if not background:
            np.testing.assert_array_equal(ctrl.sizes, np.arange(60, 140))  # one more per step
        assert max(r.relative_error for r in res.iterations[1:]) < 0.1
        assert all(r.model_scores is not None for r in res.iterations)  # scored prequentially


def test_long_run_stays_within_the_data_budget_and_keeps_tracking() -> None:
    """The bench's hour-long run in small: 100 random steps (3,000 samples) with a budget of
    300 points. Every fit stays within it, and tracking in the last 20 steps is no worse
    than in the first 20 (the budget forgets nothing the controller needs)."""
    u_max, x_max = RANGES["A"]
    cfg = PmolocConfig(u_min=0.0, u_max=u_max, x_min=0.0, x_max=x_max)
    ctrl = Watched(PmolocController(cfg, GPConfig(max_points=300, hyper_points=100)))
    segs = RandomSteps(100, 3.0, 0.0, x_max, seed=3).segments(0.1)
    res = run_closed_loop(SoftActuatorSim(ACTUATORS["A"], seed=3), ctrl, segs, LoopConfig(seed=3))
    assert res.status == "FINISHED", res.reason
    assert res.iterations[-1].num_data == 120 + 3000
    assert max(ctrl.sizes) == 300
    errors = np.array([r.tracking_error for r in res.iterations])
    assert errors[-20:].mean() <= errors[:20].mean(), (errors[:20].mean(), errors[-20:].mean())
    assert errors[-20:].mean() < 3.0, errors[-20:]


def test_the_components_have_the_capabilities_the_loop_tests_for() -> None:
    """The optional members the loop, the runner and the model scores use are the protocols
    of ``pmoloc.types``; each real component has exactly the ones it provides."""
    from pmoloc import types as P
    from pmoloc.controllers.ilmpc import IlmpcConfig, IlmpcController
    from pmoloc.models.gp import GPDynamicsModel
    from pmoloc.plants.hardware import HardwarePlant
    from pmoloc.plants.serial_rig import SerialRig

    sim = SoftActuatorSim(ACTUATORS["A"], seed=0)
    assert isinstance(sim, P.BoundedPlant) and isinstance(sim, P.EchoingPlant)
    assert not isinstance(sim, P.TimedPlant | P.TimingReporter | P.GuardedPlant | P.RecordedPlant)
    rig = HardwarePlant(SerialRig("/dev/null"), u_min=0, u_max=120, x_min=0, x_max=130)
    for capability in (P.TimedPlant, P.TimingReporter, P.GuardedPlant, P.EchoingPlant):
        assert isinstance(rig, capability), capability
    pmoloc = controller_for("A")
    assert isinstance(pmoloc, P.OnlineLearner) and isinstance(pmoloc, P.ModelBased)
    assert isinstance(pmoloc.config, P.OnlineSettings) and isinstance(pmoloc.config, P.CommandRange)
    gp = GPDynamicsModel.for_actuator(0, 120, 0, 130)
    for capability in (P.ProbabilisticModel, P.LaggedModel, P.NormalisedModel):
        assert isinstance(gp, capability), capability
    ilmpc = IlmpcController(IlmpcConfig(u_min=0, u_max=120, x_min=0, x_max=130))
    rng = np.random.default_rng(0)
    ilmpc.learn(
        rng.uniform(0, 100, (30, 2)), rng.uniform(0, 100, (30, 1)), rng.uniform(0, 100, (30, 2))
    )
    assert not isinstance(ilmpc, P.OnlineLearner) and not isinstance(ilmpc.config, P.OnlineSettings)
    assert not isinstance(ilmpc.model, P.ProbabilisticModel)
