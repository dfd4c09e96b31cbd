"""The closed loop of Algorithm 1 (docs/architecture.md), the same for every plant and controller.

::

    init: N random actions on the plant -> dataset D
    for each iteration i (one reference segment, e.g. one step command):
        controller.learn(D)                     # model learning, timed (not loop.learn: i = 0)
        for each control step t:
            u = controller.act(x_t, r_t)        # policy search, timed
            x_{t+1} = plant.step(u)
            D.append(x_t, u, x_{t+1})
            controller.observe(x_t, u, x_{t+1})  # if it has one (online updates), timed
        score the model's one-step predictions of iteration i's transitions (not timed)
        metrics of iteration i -> callbacks

The loop knows no plant or controller in particular; the tracker and the console table are
callbacks. Every sample is kept in :class:`Timeseries` (the init samples with iteration −1),
with ``late_ms``: how late the plant's step was (a real-time plant's ``last_late_ms``: its
missed deadline, 0 on time; always 0 for a simulator), and ``u_applied``: the pressure the
plant says it applied (``plant.last_applied``: the rig's echo of ``SET``, the simulator's
rounded and clipped command; NaN for a plant that does not say, and for recorded data).

Caps that bind. Every command the loop sends -- the random initial actions and every decision --
is clipped to the tightest of the bounds it is given (the actuator's ``[u_min, u_max]``), the
plant's ``u_bounds`` and the controller's ``config.u_min``/``u_max``
(:func:`command_bounds`): ``u`` in ``timeseries.csv`` is what was sent, and no command exceeds
the cap whatever a controller returns. A plant that ends with :attr:`danger` set (a rig whose
vent could not be verified, :mod:`pmoloc.plants.hardware`) fails the run with that reason.

Model scores: a controller whose ``model`` is a :class:`~pmoloc.types.ProbabilisticModel`
(PMOLOC, PILCO) gets, per iteration, the scores of that model's one-step predictions of the
iteration's transitions, outside the timed model and policy time (:mod:`pmoloc.models.scores`
says which model is scored); without one (ILMPC) :attr:`IterationResult.model_scores` is
``None``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pmoloc import metrics as M
from pmoloc import seeding, signals
from pmoloc.errors import ConfigError
from pmoloc.models import scores
from pmoloc.results import (
    TIMESERIES_COLUMNS,
    Dataset,
    IterationCallback,
    IterationResult,
    RunResult,
    Timeseries,
)
from pmoloc.types import (
    ANGLE,
    PRESSURE,
    BoundedPlant,
    CommandRange,
    Configured,
    Controller,
    Decision,
    EchoingPlant,
    GuardedPlant,
    OnlineLearner,
    OnlineSettings,
    Plant,
    RecordedPlant,
    TimedPlant,
)

__all__ = [  # the records are defined in pmoloc.results; the loop returns them
    "TIMESERIES_COLUMNS",
    "Dataset",
    "IterationCallback",
    "IterationResult",
    "LoopConfig",
    "RunResult",
    "Timeseries",
    "collect_initial_data",
    "command_bounds",
    "run_closed_loop",
    "summarize_run",
]


@dataclass(frozen=True)
class LoopConfig:
    """Options of the closed loop.

    Attributes:
        num_init_samples: N, random actions applied before learning starts.
        tolerance: ε, the relative error that counts as converged.
        stop_on_converge: end the run at the first converged iteration (Algorithm 1's
            "until desired performance achieved"); by default the whole reference runs.
        init_low, init_high: range of the random initial actions, kPa (default: the
            controller's bounds, given by the caller).
        seed: seed of the random initial actions.
        background_learning: learn in a background thread while the previous model keeps
            acting (for real-time plants: learning never stalls the 10 Hz loop); the new
            model takes over as soon as it is ready. During the very first fit there is no
            model yet: the last initial command is held (and recorded) meanwhile. Off by
            default, so that simulated runs are reproducible step for step.
        learn: learn between iterations (Algorithm 1). ``False``: ``learn`` runs once, on the
            initial data, and the model stays as it is (``online_updates`` is refused): the
            no-learning arm of a learning-effect comparison, at the same seed.
    """

    num_init_samples: int = 120
    tolerance: float = 0.01
    stop_on_converge: bool = False
    init_low: float = 0.0
    init_high: float = 120.0
    seed: int = 0
    background_learning: bool = False
    learn: bool = True

    def __post_init__(self) -> None:
        if int(self.num_init_samples) != self.num_init_samples or self.num_init_samples < 2:
            raise ConfigError(
                "loop.num_init_samples", f"must be an integer >= 2, got {self.num_init_samples}"
            )
        if not 0 < self.tolerance < 1:
            raise ConfigError("loop.tolerance", f"must be in (0, 1), got {self.tolerance}")
        if not self.init_low < self.init_high:
            raise ConfigError("loop.init_low", "init_low must be < init_high")


def command_bounds(
    plant: Plant, controller: Controller | None = None, bounds: Sequence[float] | None = None
) -> tuple[float, float]:
    """The tightest command range ``(lo, hi)``, kPa: the intersection of ``bounds`` (the
    actuator's), ``plant.u_bounds`` and the controller's ``config.u_min``/``config.u_max``
    (each where it exists).

    Raises:
        ConfigError: naming ``actuator.u_max`` if the ranges do not overlap.
    """
    los, his = [-np.inf], [np.inf]
    config = controller.config if isinstance(controller, Configured) else None
    sources = (
        bounds,
        plant.u_bounds if isinstance(plant, BoundedPlant) else None,
        (config.u_min, config.u_max) if isinstance(config, CommandRange) else None,
    )
    for pair in sources:
        if pair is None:
            continue
        lo, hi = pair
        if lo is not None:
            los.append(float(lo))
        if hi is not None:
            his.append(float(hi))
    lo, hi = max(los), min(his)
    if not lo <= hi:
        raise ConfigError("actuator.u_max", f"no command satisfies every bound: [{lo:g}, {hi:g}]")
    return lo, hi


def _cap(u: float, cap: tuple[float, float]) -> float:
    """``u`` clipped to ``cap``; NaN stays NaN (the plant refuses it as a fault)."""
    u = float(u)
    return u if math.isnan(u) else min(max(u, cap[0]), cap[1])


def _applied(plant: Plant) -> float:
    """The pressure the plant applied at its last step (``plant.last_applied``; NaN if unknown)."""
    try:
        return float(plant.last_applied) if isinstance(plant, EchoingPlant) else math.nan
    except (TypeError, ValueError):
        return math.nan


def collect_initial_data(
    plant: Plant,
    config: LoopConfig,
    data: Dataset,
    series: Timeseries,
    resolution: float = 1.0,
    cap: tuple[float, float] = (-np.inf, np.inf),
) -> np.ndarray:
    """Algorithm 1's init: ``N`` random actions on the plant, recorded; returns the state.

    A plant that carries recorded initial data (``plant.initial_data = (X, U, Y)``, e.g. the
    GP surrogate's D2) provides its first ``N`` transitions instead (the paper's protocol).
    Every action is clipped to ``cap`` (:func:`command_bounds`).
    """
    init = plant.initial_data if isinstance(plant, RecordedPlant) else None
    if init is not None:
        X, U, Y = init
        n = min(config.num_init_samples, len(X))
        t0 = -n * plant.dt
        for k in range(n):
            data.append(X[k], float(U[k, 0]), Y[k])
            series.append(
                t0 + (k + 1) * plant.dt,
                -1,
                np.nan,
                Y[k, ANGLE],
                Y[k, PRESSURE],
                U[k, 0],
                np.nan,
                0.0,
                0.0,
                np.nan,
            )
        return plant.reset()
    rng = seeding.rng(config.seed, "initial_data")  # not the reference's numbers
    x = plant.reset()
    t0 = -config.num_init_samples * plant.dt
    for k in range(config.num_init_samples):
        u = rng.uniform(config.init_low, config.init_high)
        if resolution > 0:
            u = float(np.round(u / resolution) * resolution)
        u = _cap(u, cap)
        y = plant.step(u)
        data.append(x, u, y)
        series.append(
            t0 + (k + 1) * plant.dt,
            -1,
            np.nan,
            y[ANGLE],
            y[PRESSURE],
            u,
            np.nan,
            0.0,
            _late_ms(plant),
            _applied(plant),
        )
        x = y
    return x


def run_closed_loop(
    plant: Plant,
    controller: Controller,
    segments: Sequence[np.ndarray],
    config: LoopConfig,
    callbacks: Sequence[IterationCallback] = (),
    resolution: float = 1.0,
    series: Timeseries | None = None,
    u_bounds: Sequence[float] | None = None,
) -> RunResult:
    """Run Algorithm 1 and return every sample, iteration and the summary metrics.

    An exception or Ctrl-C ends the run early: the plant is closed, and the partial result
    comes back with ``status`` ``"FAILED"`` or ``"KILLED"`` and the ``reason``. Closing the
    plant and the series is :func:`pmoloc.signals.shielded`: a second Ctrl-C does not cut it
    short. A series whose file could not be written to the end (:attr:`Timeseries.error`)
    fails the run with that reason; its rows are all in the result.

    Args:
        plant: the actuator.
        controller: the learning controller.
        segments: reference angles, one array per iteration (see :mod:`pmoloc.references`).
        config: loop options.
        callbacks: called with each :class:`IterationResult` as soon as it is known.
        resolution: valve resolution used to round the random initial actions, kPa.
        series: where samples go (e.g. a :class:`Timeseries` streaming to a CSV file).
        u_bounds: the actuator's command range ``(u_min, u_max)``, kPa; composed with the
            plant's and the controller's into the cap every command is clipped to
            (:func:`command_bounds`).

    Raises:
        ConfigError: the bounds do not overlap (before the plant is touched).
    """
    data, series = Dataset(), series if series is not None else Timeseries()
    results: list[IterationResult] = []
    status, reason = "FINISHED", ""
    cap = command_bounds(plant, controller, u_bounds)
    if not config.learn and _updates_online(controller):
        raise ConfigError(
            "loop.learn",
            "false freezes the model after the initial data, but the controller adds every "
            "new transition to it (controller.online_updates=true): set one of them",
        )
    try:
        x = collect_initial_data(plant, config, data, series, resolution, cap)
        t = 0.0
        for i, ref in enumerate(segments):
            res, x, t = _iteration(plant, controller, config, data, series, i, ref, x, t, cap)
            results.append(res)
            for cb in callbacks:
                cb(res)
            if config.stop_on_converge and res.relative_error < config.tolerance:
                break
    except KeyboardInterrupt as exc:  # Ctrl-C, or a signal of pmoloc.signals (its name)
        status, reason = "KILLED", f"interrupted ({str(exc) or 'SIGINT'})"
    except Exception as exc:  # keep every sample recorded so far; the caller reports
        status, reason = "FAILED", f"{type(exc).__name__}: {exc}"
    finally:
        with signals.shielded("closing the plant"):
            try:
                plant.close()
            finally:
                series.close()
    danger = plant.danger if isinstance(plant, GuardedPlant) else None
    if danger:  # a vent that was not verified outweighs any other ending
        reason = reason if danger in reason else f"{danger}; {reason}" if reason else danger
        status = "FAILED"
    if series.error is not None:
        message = f"{series.error}; every sample is kept in the result"
        reason = f"{reason}; {message}" if reason else message
        status = "FAILED" if status == "FINISHED" else status
    return RunResult(results, series, summarize_run(results, config.tolerance), status, reason)


def _late_ms(plant: Plant) -> float:
    """How late the plant's last step was, ms (``plant.last_late_ms``; 0 without one)."""
    return float(plant.last_late_ms) if isinstance(plant, TimedPlant) else 0.0


class _Learner:
    """Runs ``controller.learn`` now, or in a background thread, and times it."""

    def __init__(
        self, controller: Controller, data: Dataset, background: bool, learn: bool = True
    ) -> None:
        self.seconds, self.error, self.thread = 0.0, None, None
        if not learn:  # frozen (loop.learn=false): the model of the initial data acts on
            return
        X, U, Y = (a.copy() for a in data.arrays())
        if not background:
            self._run(controller, X, U, Y)
            self.thread = None
            if self.error is not None:
                raise self.error
            return
        self.thread = threading.Thread(
            target=self._run, args=(controller, X, U, Y), name="pmoloc-learn", daemon=True
        )
        self.thread.start()

    def _run(self, controller: Controller, X, U, Y) -> None:
        tic = time.perf_counter()
        try:
            controller.learn(X, U, Y)
        except Exception as exc:  # re-raised in the control thread by wait()
            self.error = exc
        self.seconds = time.perf_counter() - tic

    def wait(self) -> float:
        """Join the learner (if any), re-raise its error, return the learning wall time."""
        if self.thread is not None:
            self.thread.join()
            self.thread = None
        if self.error is not None:
            raise self.error
        return self.seconds


def _iteration(plant, controller, config, data, series, i, ref, x, t, cap=(-np.inf, np.inf)):
    """One iteration: learn on all data so far (only the first, if not ``config.learn``),
    then track the segment ``ref``."""
    learner = _Learner(controller, data, config.background_learning, config.learn or i == 0)
    if learner.thread is None:
        controller.begin_iteration(ref)
    y0, policy_time, update_time = float(x[ANGLE]), 0.0, 0.0
    observe = controller.observe if isinstance(controller, OnlineLearner) else None
    hold = float(data.arrays()[1][-1, 0])  # the last command, held until a first model exists
    angles = np.empty(len(ref))
    n0 = data.n  # this iteration's transitions are data rows n0..
    prequential = observe is not None and _updates_online(controller)
    pred_mean, pred_var = np.full((len(ref), len(x)), np.nan), np.full((len(ref), len(x)), np.nan)
    held = 0
    for k, r in enumerate(ref):
        if learner.thread is not None and not learner.thread.is_alive():
            learner.wait()
            controller.begin_iteration(ref[k:])
        if learner.thread is not None and i == 0:  # no model yet: keep the 10 Hz loop going
            d = Decision(u=hold, u_opt=float("nan"))
            held += 1
        else:
            tic = time.perf_counter()
            d = controller.act(x, float(r))
            policy_time += time.perf_counter() - tic
        u = _cap(d.u, cap)  # what is sent, learned from and recorded
        y = plant.step(u)
        data.append(x, u, y)
        if prequential:  # the model as it is now, before it sees this transition
            model = scores.predictor_of(controller)
            pred = None if model is None else scores.predict_last(model, x, u, *data.arrays())
            if pred is not None:
                pred_mean[k], pred_var[k] = pred
        if observe is not None:
            tic = time.perf_counter()
            observe(x, u, y)
            update_time += time.perf_counter() - tic
        t += plant.dt
        series.append(
            t, i, r, y[ANGLE], y[PRESSURE], u, d.u_opt, d.v, _late_ms(plant), _applied(plant)
        )
        angles[k] = y[ANGLE]
        x = y
    model_time = learner.wait() + update_time
    err = M.iteration_error(ref, angles)
    res = IterationResult(
        index=i,
        reference_peak=float(np.max(np.abs(ref))),
        tracking_error=err,
        relative_error=M.relative_error(err, ref),
        step=_step_of(ref, angles, y0, plant.dt),
        model_time_s=model_time,
        policy_time_s=policy_time,
        num_data=data.n,
        model_scores=_model_scores(
            controller, data, n0, (pred_mean, pred_var) if prequential else None
        ),
        held_steps=held,
        steady_state_error=M.steady_state_error(ref, angles, plant.dt),
    )
    return res, x, t


def _updates_online(controller: Controller) -> bool:
    """Does the controller change its model within an iteration (``config.online_updates``)?"""
    config = controller.config if isinstance(controller, Configured) else None
    return bool(config.online_updates) if isinstance(config, OnlineSettings) else False


def _model_scores(controller, data, n0, predictions):
    """The scores of the iteration's transitions (data rows ``n0:``); ``None`` without a model."""
    model = scores.predictor_of(controller)
    return None if model is None else scores.score_iteration(model, *data.arrays(), n0, predictions)


def _step_of(ref: np.ndarray, angles: np.ndarray, y0: float, dt: float) -> M.StepInfo:
    """Step-response figures of a constant segment; NaN for a varying one."""
    if np.ptp(ref) > 1e-9:
        return M.StepInfo()
    t = dt * np.arange(1, len(ref) + 1)
    return M.step_info(t, angles, y0=y0, target=float(ref[0]))


def summarize_run(results: Sequence[IterationResult], tolerance: float) -> M.RunMetrics:
    """The per-run metrics of docs/metrics.md (step response of the final iteration)."""
    return M.summarize(
        [r.tracking_error for r in results],
        [r.relative_error for r in results],
        tolerance,
        results[-1].step if results else M.StepInfo(),
        model_time_s=sum(r.model_time_s for r in results),
        policy_time_s=sum(r.policy_time_s for r in results),
        steady_state_errors=[r.steady_state_error for r in results],
    )
