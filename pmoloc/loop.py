"""The closed loop of Algorithm 1 (DESIGN.md §2), the same for every plant and controller.

::

    init: N random actions on the plant -> dataset D
    for each iteration i (one reference segment, e.g. one step command):
        controller.learn(D)                     # model learning, timed
        for each control step t:
            u = controller.act(x_t, r_t)        # policy search, timed
            x_{t+1} = plant.step(u)
            D.append(x_t, u, x_{t+1})
        metrics of iteration i -> callbacks

The loop knows no plant or controller in particular; the tracker and the console table are
callbacks. Every sample is kept in :class:`Timeseries` (the init samples with iteration −1).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from pmoloc import metrics as M
from pmoloc.errors import ConfigError
from pmoloc.types import ANGLE, PRESSURE, Controller, Plant

TIMESERIES_COLUMNS = ("t", "iteration", "reference", "angle", "pressure", "u", "u_opt", "v")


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
    """

    num_init_samples: int = 120
    tolerance: float = 0.01
    stop_on_converge: bool = False
    init_low: float = 0.0
    init_high: float = 120.0
    seed: int = 0

    def __post_init__(self) -> None:
        if int(self.num_init_samples) != self.num_init_samples or self.num_init_samples < 2:
            raise ConfigError(
                "loop.num_init_samples", f"must be an integer >= 2, got {self.num_init_samples}"
            )
        if not 0 < self.tolerance < 1:
            raise ConfigError("loop.tolerance", f"must be in (0, 1), got {self.tolerance}")
        if not self.init_low < self.init_high:
            raise ConfigError("loop.init_low", "init_low must be < init_high")


@dataclass(frozen=True)
class IterationResult:
    """The outcome of one iteration (one reference segment)."""

    index: int
    reference_peak: float
    tracking_error: float
    relative_error: float
    step: M.StepInfo
    model_time_s: float
    policy_time_s: float
    num_data: int


@dataclass
class Timeseries:
    """Every sample of a run; columns as in :data:`TIMESERIES_COLUMNS`."""

    rows: list[tuple[float, ...]] = field(default_factory=list)

    def append(self, *row: float) -> None:
        self.rows.append(tuple(float(v) for v in row))

    def as_arrays(self) -> dict[str, np.ndarray]:
        data = np.array(self.rows, dtype=float).reshape(-1, len(TIMESERIES_COLUMNS))
        return {name: data[:, j] for j, name in enumerate(TIMESERIES_COLUMNS)}

    def write_csv(self, path) -> None:
        with open(path, "w") as f:
            f.write(",".join(TIMESERIES_COLUMNS) + "\n")
            for row in self.rows:
                f.write(",".join(f"{v:.6g}" for v in row) + "\n")


@dataclass
class RunResult:
    """A whole run: iterations, every sample, and the summary metrics (DESIGN §8)."""

    iterations: list[IterationResult]
    timeseries: Timeseries
    metrics: M.RunMetrics
    status: str = "FINISHED"
    reason: str = ""


class Dataset:
    """Transitions ``(x_t, u_t, x_{t+1})`` in growing preallocated arrays."""

    def __init__(self, nx: int = 2, nu: int = 1, capacity: int = 1024) -> None:
        self._X = np.empty((capacity, nx))
        self._U = np.empty((capacity, nu))
        self._Y = np.empty((capacity, nx))
        self.n = 0

    def append(self, x: np.ndarray, u: float, y: np.ndarray) -> None:
        if self.n == len(self._X):
            self._X, self._U, self._Y = (
                np.concatenate([a, np.empty_like(a)]) for a in (self._X, self._U, self._Y)
            )
        self._X[self.n], self._U[self.n], self._Y[self.n] = x, u, y
        self.n += 1

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._X[: self.n], self._U[: self.n], self._Y[: self.n]


IterationCallback = Callable[[IterationResult], None]


def collect_initial_data(
    plant: Plant, config: LoopConfig, data: Dataset, series: Timeseries, resolution: float = 1.0
) -> np.ndarray:
    """Apply ``N`` random actions (Algorithm 1's init) and record them; returns the last state."""
    rng = np.random.default_rng(config.seed)
    x = plant.reset()
    t0 = -config.num_init_samples * plant.dt
    for k in range(config.num_init_samples):
        u = rng.uniform(config.init_low, config.init_high)
        if resolution > 0:
            u = float(np.round(u / resolution) * resolution)
        y = plant.step(u)
        data.append(x, u, y)
        series.append(t0 + (k + 1) * plant.dt, -1, np.nan, y[ANGLE], y[PRESSURE], u, np.nan, 0.0)
        x = y
    return x


def run_closed_loop(
    plant: Plant,
    controller: Controller,
    segments: Sequence[np.ndarray],
    config: LoopConfig,
    callbacks: Sequence[IterationCallback] = (),
    resolution: float = 1.0,
) -> RunResult:
    """Run Algorithm 1 and return every sample, iteration and the summary metrics.

    An exception or Ctrl-C ends the run early: the plant is closed, and the partial result
    comes back with ``status`` ``"FAILED"`` or ``"KILLED"`` and the ``reason``.

    Args:
        plant: the actuator.
        controller: the learning controller.
        segments: reference angles, one array per iteration (see :mod:`pmoloc.references`).
        config: loop options.
        callbacks: called with each :class:`IterationResult` as soon as it is known.
        resolution: valve resolution used to round the random initial actions, kPa.
    """
    data, series = Dataset(), Timeseries()
    results: list[IterationResult] = []
    status, reason = "FINISHED", ""
    try:
        _iterate(plant, controller, segments, config, callbacks, resolution, data, series, results)
    except KeyboardInterrupt:
        status, reason = "KILLED", "interrupted (SIGINT)"
    except Exception as exc:  # keep every sample recorded so far; the caller reports
        status, reason = "FAILED", f"{type(exc).__name__}: {exc}"
    finally:
        plant.close()
    return RunResult(results, series, summarize_run(results, config.tolerance), status, reason)


def _iterate(plant, controller, segments, config, callbacks, resolution, data, series, results):
    x = collect_initial_data(plant, config, data, series, resolution)
    t = 0.0
    for i, ref in enumerate(segments):
        tic = time.perf_counter()
        controller.learn(*data.arrays())
        model_time = time.perf_counter() - tic
        controller.begin_iteration(ref)
        y0, policy_time = float(x[ANGLE]), 0.0
        angles = np.empty(len(ref))
        for k, r in enumerate(ref):
            tic = time.perf_counter()
            d = controller.act(x, float(r))
            policy_time += time.perf_counter() - tic
            y = plant.step(d.u)
            data.append(x, d.u, y)
            t += plant.dt
            series.append(t, i, r, y[ANGLE], y[PRESSURE], d.u, d.u_opt, d.v)
            angles[k] = y[ANGLE]
            x = y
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
        )
        results.append(res)
        for cb in callbacks:
            cb(res)
        if config.stop_on_converge and res.relative_error < config.tolerance:
            break


def _step_of(ref: np.ndarray, angles: np.ndarray, y0: float, dt: float) -> M.StepInfo:
    """Step-response figures of a constant segment; NaN for a varying one."""
    if np.ptp(ref) > 1e-9:
        return M.StepInfo()
    t = dt * np.arange(1, len(ref) + 1)
    return M.step_info(t, angles, y0=y0, target=float(ref[0]))


def summarize_run(results: Sequence[IterationResult], tolerance: float) -> M.RunMetrics:
    """The per-run metrics of DESIGN §8 (step response of the final iteration)."""
    return M.summarize(
        [r.tracking_error for r in results],
        [r.relative_error for r in results],
        tolerance,
        results[-1].step if results else M.StepInfo(),
        model_time_s=sum(r.model_time_s for r in results),
        policy_time_s=sum(r.policy_time_s for r in results),
    )
