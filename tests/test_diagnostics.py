"""Model diagnostics: the one-step scores against Gaussian data of known calibration, and in
the closed loop (logged per iteration for a GP controller, absent for ILMPC)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
import pytest
from matplotlib.colors import to_hex
from scipy.stats import norm
from shared import new_store

from pmoloc.analysis import diagnostics as D
from pmoloc.analysis.plots import PALETTE, model_figure
from pmoloc.controllers.ilmpc import IlmpcConfig, IlmpcController
from pmoloc.controllers.pilco.controller import PilcoConfig, PilcoController
from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController
from pmoloc.loop import LoopConfig, run_closed_loop
from pmoloc.models import scores as S
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim
from pmoloc.references import Steps
from pmoloc.tracking.summary import iteration_row
from pmoloc.tracking.tracker import RunTracker

T = 20_000  #: synthetic transitions


def gaussian_data(seed: int = 0, E: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``T x E`` means, heteroscedastic variances and draws ``y ~ N(mean, var)``."""
    rng = np.random.default_rng(seed)
    mean = rng.uniform(-50, 50, (T, E))
    var = rng.uniform(0.1, 4.0, (T, E))
    return rng.normal(mean, np.sqrt(var)), mean, var


def binomial_tolerance(p: float, n: int, z: float = 4.0) -> float:
    return z * math.sqrt(p * (1 - p) / n)


# ---------------------------------------------------------------- scores of known calibration
def test_a_calibrated_model_covers_95_percent_and_has_the_expected_nlpd() -> None:
    y, mean, var = gaussian_data()
    s = S.one_step_scores(y, mean, var)
    assert s["n"] == T
    np.testing.assert_allclose(s["coverage95"], 0.95, atol=binomial_tolerance(0.95, T))
    # E[-log N(y; μ, σ²)] = ½ log(2πσ²) + ½; the sd of ½ z² is 1/√2
    expected = (0.5 * np.log(2 * np.pi * var) + 0.5).mean(0)
    np.testing.assert_allclose(s["nlpd"], expected, atol=4 / math.sqrt(2 * T))
    # RMSE ≈ RMS predictive sd when calibrated
    np.testing.assert_allclose(s["rmse"], s["pred_sd"], rtol=0.03)
    np.testing.assert_allclose(s["pred_sd"], np.sqrt(var.mean(0)))


def test_an_over_confident_model_covers_less_and_scores_worse() -> None:
    y, mean, var = gaussian_data(1)
    good = S.one_step_scores(y, mean, var)
    over = S.one_step_scores(y, mean, var / 4)  # σ halved: the interval is μ ± 0.98 σ_true
    p = 2 * norm.cdf(S.Z95 / 2) - 1  # 0.673
    np.testing.assert_allclose(over["coverage95"], p, atol=binomial_tolerance(p, T))
    assert (over["coverage95"] < good["coverage95"] - 0.2).all()
    # E[NLPD] rises by ½ log(1/4) + ½ · 4 − ½ = 1.5 − log 2
    np.testing.assert_allclose(over["nlpd"] - good["nlpd"], 1.5 - math.log(2), atol=0.05)
    np.testing.assert_allclose(over["rmse"], good["rmse"])  # the means are the same


def test_an_under_confident_model_covers_more_and_scores_worse() -> None:
    y, mean, var = gaussian_data(2)
    good = S.one_step_scores(y, mean, var)
    under = S.one_step_scores(y, mean, 4 * var)
    assert (under["coverage95"] > 0.999).all()
    np.testing.assert_allclose(under["nlpd"] - good["nlpd"], math.log(2) - 0.375, atol=0.03)


def test_nlpd_units_and_the_logged_names() -> None:
    y, mean, var = gaussian_data(3)
    scale = np.array([130.0, 120.0])
    phys, normd = S.one_step_scores(y, mean, var), S.one_step_scores(y, mean, var, scale)
    np.testing.assert_allclose(phys["nlpd"] - normd["nlpd"], np.log(scale))
    np.testing.assert_array_equal(phys["coverage95"], normd["coverage95"])
    np.testing.assert_array_equal(phys["rmse"], normd["rmse"])
    m = S.model_metrics(normd)
    assert tuple(m) == S.METRICS
    assert m["model_nlpd"] == pytest.approx(normd["nlpd"].mean())
    assert m["model_coverage95"] == pytest.approx(normd["coverage95"].mean())
    assert m["model_rmse_deg"] == normd["rmse"][0] and m["model_rmse_kpa"] == normd["rmse"][1]
    assert m["model_coverage95_angle"] == normd["coverage95"][0]
    assert m["model_coverage95_pressure"] == normd["coverage95"][1]


def test_hand_computed_scores() -> None:
    """Two transitions, one output: residuals 0 and 3 with σ = 1."""
    s = S.one_step_scores([[0.0], [3.0]], [[0.0], [0.0]], [[1.0], [1.0]])
    assert s["coverage95"][0] == 0.5
    assert s["rmse"][0] == pytest.approx(math.sqrt(4.5))
    assert s["nlpd"][0] == pytest.approx(0.5 * math.log(2 * math.pi) + 0.5 * 4.5)


def test_non_finite_rows_are_left_out_and_bad_input_is_refused() -> None:
    y, mean, var = (a[:10] for a in gaussian_data(4))
    ref = S.one_step_scores(y[:8], mean[:8], var[:8])
    mean = mean.copy()
    mean[8, 0], y[9, 1] = np.nan, np.inf
    s = S.one_step_scores(y, mean, var)
    assert s["n"] == 8
    np.testing.assert_array_equal(s["nlpd"], ref["nlpd"])
    empty = S.one_step_scores(np.full((3, 2), np.nan), mean[:3], var[:3])
    assert empty["n"] == 0 and np.isnan(empty["coverage95"]).all()
    assert S.metrics_of_predictions(np.full((3, 2), np.nan), mean[:3], var[:3]) is None
    with pytest.raises(ValueError, match="T x E"):
        S.one_step_scores(y, mean[:, :1], var)
    with pytest.raises(ValueError, match="> 0"):
        S.one_step_scores(y[:8], mean[:8], np.zeros((8, 2)))
    with pytest.raises(ValueError, match="scale"):
        S.one_step_scores(y, mean, var, scale=[1.0, 0.0])


def test_run_means_skip_iterations_without_scores() -> None:
    a = {"model_nlpd": -3.0, "model_rmse_deg": 1.0, "model_coverage95": 0.9}
    b = {"model_nlpd": -4.0, "model_rmse_deg": 2.0, "model_coverage95": 1.0}
    assert D.run_means([a, None, b]) == {
        "model_nlpd_mean": -3.5,
        "model_rmse_deg_mean": 1.5,
        "model_coverage95_mean": 0.95,
    }
    assert D.run_means([None, None]) == dict.fromkeys(D.RUN_METRICS)
    s = D.series([0, 1, 2], [a, None, b])
    np.testing.assert_array_equal(s["iteration"], [0, 2])
    np.testing.assert_array_equal(s["model_coverage95"], [0.9, 1.0])
    assert np.isnan(s["model_rmse_kpa"]).all()  # a name the rows lack


def test_model_figure_has_three_panels_and_the_nominal_line() -> None:
    it = np.arange(4)
    fig = model_figure(
        it,
        nlpd=[-3, -3.5, -4, -4.1],
        rmse={"angle (°)": [2, 1.5, 1, 1]},
        coverage={"angle": [0.5, 0.8, 0.9, 1.0], "pressure": [1, 1, 0.9, 0.95]},
        predicted_sd={"angle (°)": [1, 1, 1, 1]},
    )
    ax_c, ax_r, ax_n = fig.axes
    dashed = [ln for ln in ax_c.get_lines() if ln.get_linestyle() == "--"]
    assert len(dashed) == 1 and set(dashed[0].get_ydata()) == {0.95}
    assert len(ax_c.get_lines()) == 3 and len(ax_r.get_lines()) == 2 and len(ax_n.get_lines()) == 1
    colours = [to_hex(ln.get_color()) for ln in ax_c.get_lines()[1:]]
    assert colours == [c.lower() for c in PALETTE[:2]]  # the project's palette, not tab10
    for ax in fig.axes:  # legends right of the axes, never over the data
        assert ax.get_legend().get_bbox_to_anchor().x0 > ax.bbox.x1
    fig.savefig(Path("/dev/null"), format="png")
    with pytest.raises(ValueError, match="coverage"):
        model_figure(it, nlpd=it, rmse=it, coverage=[0.9, 0.9])


# ---------------------------------------------------------------- in the closed loop
def pmoloc_a(**kw) -> PmolocController:
    return PmolocController(PmolocConfig(u_min=0, u_max=120, x_min=0, x_max=130, **kw))


class Recording:
    """A controller wrapper keeping each iteration's model (PMOLOC fits a new object per
    ``learn``) and the number of points it was fitted on."""

    def __init__(self, inner: PmolocController) -> None:
        self.inner, self.name, self.fitted = inner, inner.name, []

    @property
    def model(self):
        return self.inner.model

    def learn(self, X, U, Y) -> None:
        self.inner.learn(X, U, Y)
        self.fitted.append((self.inner.model, len(X)))

    def begin_iteration(self, ref) -> None:
        self.inner.begin_iteration(ref)

    def act(self, x, r):
        return self.inner.act(x, r)


def short_run(controller, seed: int = 0, callbacks=()):
    plant = SoftActuatorSim(ACTUATORS["A"], seed=seed)
    loop = LoopConfig(num_init_samples=40, init_high=120.0, seed=seed)
    segs = Steps([40, 90, 60], 3.0).segments(0.1)
    return run_closed_loop(plant, controller, segs, loop, callbacks=callbacks)


@dataclass(frozen=True)
class LoggedRun:
    """A short PMOLOC run whose iterations were logged to an MLflow run and saved."""

    res: Any
    ctrl: Recording
    uri: str
    run_id: str
    out: Path


@pytest.fixture(scope="module")
def logged_run(tmp_path_factory: pytest.TempPathFactory) -> LoggedRun:
    """One short PMOLOC run for the tests that only read it: the models it acted with
    (:class:`Recording`) and what its tracker logged. Recording every fit and logging every
    iteration leave the run itself unchanged."""
    tmp = tmp_path_factory.mktemp("diag-run")
    uri = new_store(tmp / "mlflow.db")
    tracker = RunTracker(tmp / "out", "diag", "pmoloc", tracking_uri=uri)
    ctrl = Recording(pmoloc_a())
    res = short_run(ctrl, callbacks=[tracker.log_iteration])
    tracker.save(res)
    tracker.end(res.status, res.reason)
    return LoggedRun(res, ctrl, uri, tracker.run_id, tmp / "out")


def test_each_iteration_scores_the_model_that_acted_on_held_out_transitions(
    logged_run: LoggedRun,
) -> None:
    ctrl, res = logged_run.ctrl, logged_run.res
    assert res.status == "FINISHED", res.reason
    ts = res.timeseries.as_arrays()
    states = np.column_stack([ts["angle"], ts["pressure"]])  # row m: the state after step m
    assert len(ctrl.fitted) == len(res.iterations) == 3
    n0 = 40
    for r, (model, n_fit) in zip(res.iterations, ctrl.fitted, strict=True):
        assert n_fit == n0 and model.num_points == n0  # fitted before the iteration only
        # recompute: the states before each step of the iteration, its commands, the next states
        rows = np.arange(n0, r.num_data)
        expected = S.score_transitions(model, states[rows - 1], ts["u"][rows, None], states[rows])
        assert r.model_scores == pytest.approx(expected)
        assert set(r.model_scores) == set(S.METRICS)
        assert all(math.isfinite(v) for v in r.model_scores.values())
        assert 0.0 <= r.model_scores["model_coverage95"] <= 1.0
        n0 = r.num_data


def test_online_updates_are_scored_prequentially() -> None:
    """With online updates the end-of-iteration model has seen the iteration: each transition
    is then predicted as it arrives, before ``observe`` adds it."""
    ctrl = pmoloc_a(online_updates=True)
    res = short_run(ctrl)
    assert res.status == "FINISHED", res.reason
    last = res.iterations[-1]
    X, U, Y = _rows_of_last_iteration(res)
    in_sample = S.score_transitions(ctrl.model, X, U, Y)  # the model after the iteration
    assert ctrl.model.num_points == last.num_data
    assert last.model_scores["model_rmse_deg"] > in_sample["model_rmse_deg"]
    assert all(math.isfinite(v) for r in res.iterations for v in r.model_scores.values())


def _rows_of_last_iteration(res):
    ts = res.timeseries.as_arrays()
    states = np.column_stack([ts["angle"], ts["pressure"]])
    it = ts["iteration"]
    k = np.flatnonzero(it == it.max())
    return states[k - 1], ts["u"][k, None], states[k]


def test_a_run_logs_the_model_metrics_for_every_iteration(logged_run: LoggedRun) -> None:
    res, run_id = logged_run.res, logged_run.run_id
    client = mlflow.MlflowClient(tracking_uri=logged_run.uri)
    for name in (
        "model_nlpd",
        "model_rmse_deg",
        "model_coverage95",
        "model_rmse_kpa",
        "model_coverage95_angle",
        "model_coverage95_pressure",
    ):
        history = client.get_metric_history(run_id, name)
        assert sorted(m.step for m in history) == [0, 1, 2], name
        by_step = {m.step: m.value for m in history}
        for r in res.iterations:
            # MLflow keeps 6 significant digits (pmoloc.tracking.summary.METRIC_DIGITS)
            assert by_step[r.index] == pytest.approx(r.model_scores[name], rel=1e-5)
    rows = json.loads((logged_run.out / "summary.json").read_text())["iterations"]
    assert [row["model_coverage95"] for row in rows] == pytest.approx(
        [r.model_scores["model_coverage95"] for r in res.iterations]
    )


def test_ilmpc_has_no_model_metrics_and_does_not_fail(tmp_path: Path) -> None:
    uri = new_store(tmp_path / "mlflow.db")
    tracker = RunTracker(tmp_path / "out", "diag", "ilmpc", tracking_uri=uri)
    ctrl = IlmpcController(IlmpcConfig(u_min=0, u_max=120, x_min=0, x_max=130))
    assert S.predictor_of(ctrl) is None
    res = short_run(ctrl, callbacks=[tracker.log_iteration])
    assert res.status == "FINISHED", res.reason
    tracker.save(res)
    tracker.end(res.status, res.reason)
    assert all(r.model_scores is None for r in res.iterations)
    assert iteration_row(res.iterations[0])["model_nlpd"] is None  # null, not NaN
    logged = mlflow.MlflowClient(tracking_uri=uri).get_run(tracker.run_id).data.metrics
    assert "tracking_error" in logged and not set(logged) & {*S.METRICS, *D.RUN_METRICS}
    assert D.figure([r.index for r in res.iterations], [None] * 3) is None


def test_pilco_exposes_its_gp_to_the_diagnostics() -> None:
    ctrl = PilcoController(PilcoConfig(u_min=0, u_max=120, x_min=0, x_max=130))
    assert S.predictor_of(ctrl) is ctrl.model
    assert S.predict_transitions(ctrl.model, np.zeros((2, 2)), np.zeros((2, 1))) is None  # unfitted


def test_run_experiment_writes_model_png_and_run_means(tmp_path: Path) -> None:
    from experiments.runner import compose_run
    from pmoloc.runner import run_experiment

    uri = new_store(tmp_path / "mlflow.db")
    for controller in ("pmoloc", "ilmpc"):
        cfg = compose_run(["smoke=true", f"controller={controller}", f"mlflow.tracking_uri={uri}"])
        out = tmp_path / controller
        outcome = run_experiment(cfg, out)
        summary = json.loads((out / "summary.json").read_text())
        logged = mlflow.MlflowClient(tracking_uri=uri).get_run(outcome.run_id).data.metrics
        if controller == "pmoloc":
            assert (out / "model.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
            cov = [it["model_coverage95"] for it in summary["iterations"]]
            assert summary["model_coverage95_mean"] == pytest.approx(np.mean(cov))
            assert logged["model_coverage95_mean"] == pytest.approx(np.mean(cov), rel=1e-5)
        else:
            assert not (out / "model.png").exists()
            assert summary["model_coverage95_mean"] is None
            assert not set(logged) & {*S.METRICS, *D.RUN_METRICS}


def test_the_scores_keep_their_names_in_the_diagnostics_module() -> None:
    """The scores are a model operation (``pmoloc.models.scores``); the names the docs give
    under ``pmoloc.analysis.diagnostics`` are the same objects."""
    for name in ("METRICS", "Z95", "one_step_scores", "score_transitions", "predictor_of"):
        assert getattr(D, name) is getattr(S, name), name
    assert set(D.RUN_METRICS) == {
        f"{m}_mean" for m in ("model_nlpd", "model_rmse_deg", "model_coverage95")
    }
