"""Tracking metrics as pure functions of numpy arrays (docs/metrics.md).

Simulated and recorded runs share one code path: every function takes plain arrays (or
floats) and returns floats, with NaN where a quantity is undefined, in the manner of
python-control's ``step_info`` (``null`` in ``summary.json``, which is strict JSON). Two
quantities need a floor to be defined everywhere:

* a **zero-size step** -- a command less than :data:`MIN_STEP_DEG` (2°) from the angle where
  the actuator is (ten steps at the same angle: every step after the first) -- has no rise
  time, settling time or overshoot (NaN): below 2° the "step" is the residual tracking error
  and the sensor noise (sd 0.25° on the simulated actuators), and percentages of it measure
  noise (a 0.48° "step" gave a 300.9 % overshoot);
* the **relative error** divides by the reference's magnitude floored at
  :data:`REFERENCE_FLOOR_DEG` (1°): a reference at 0° gives ``e_i / 1°``, not infinity.

* :func:`iteration_error` -- eq. 12, the RMS error of one iteration;
* :func:`relative_error` -- ``e_i / max(|r_i|_inf, 1°)``;
* :func:`converged_iteration` -- the first iteration whose relative error is below ``ε``
  (the paper's definition: Algorithm 1's stopping rule);
* :func:`sustained_iteration` -- the first iteration from which it stays below ``ε``;
* :func:`step_info` -- rise time, settling time and overshoot of one step response;
* :func:`steady_state_error` -- the mean ``|r - θ|`` over the last second of a step: the
  offset that is left once the transient is over;
* :func:`summarize` -- the per-run numbers logged to MLflow and ``summary.json``.

The field names of :class:`RunMetrics` are the MLflow metric names of docs/metrics.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

_INTEGER_METRICS = ("converged_iteration", "sustained_iteration", "converged")
MIN_STEP_DEG = 2.0  #: a step smaller than this (deg) has no rise, settling or overshoot
REFERENCE_FLOOR_DEG = 1.0  #: the least magnitude a relative error divides by (deg)
STEADY_WINDOW_S = 1.0  #: the end of a step whose error is its steady-state error (s)


def _as_1d(name: str, values: np.ndarray | Sequence[float]) -> np.ndarray:
    """Return ``values`` as a non-empty 1-D float array, or raise ``ValueError`` naming it."""
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} must not be empty")
    return arr


def _reference_and_angle(
    reference: np.ndarray | Sequence[float] | float, angle: np.ndarray | Sequence[float]
) -> tuple[np.ndarray, np.ndarray]:
    """``(r, θ)`` as 1-D float arrays of one length (a scalar reference broadcast), or raise
    ``ValueError`` naming what is wrong."""
    theta = _as_1d("angle", angle)
    r = np.asarray(reference, dtype=float)
    if r.ndim == 0:
        r = np.full_like(theta, float(r))
    r = _as_1d("reference", r)
    if r.shape != theta.shape:
        raise ValueError(
            f"reference and angle must have equal length, got {r.size} and {theta.size}"
        )
    return r, theta


def iteration_error(
    reference: np.ndarray | Sequence[float] | float, angle: np.ndarray | Sequence[float]
) -> float:
    """Iteration error, eq. 12: ``e_i = sqrt(mean_t (r_t - θ_t)^2)``.

    Args:
        reference: the ``T`` reference angles of the iteration (deg); a scalar stands for a
            constant step command and is broadcast.
        angle: the ``T`` measured angles after each action (deg).

    Returns:
        The RMS tracking error in degrees.

    Raises:
        ValueError: if ``angle`` is empty or not 1-D, or the lengths differ.
    """
    r, theta = _reference_and_angle(reference, angle)
    return float(np.sqrt(np.mean((r - theta) ** 2)))


def relative_error(
    error: float,
    reference: np.ndarray | Sequence[float] | float,
    floor: float = REFERENCE_FLOOR_DEG,
) -> float:
    """Relative error ``e_i / max(|r_i|_inf, floor)`` (docs/metrics.md).

    Args:
        error: the iteration error ``e_i`` (deg), e.g. from :func:`iteration_error`.
        reference: the iteration's reference angles (deg), or the step command as a scalar.
        floor: the least magnitude divided by (deg, > 0): a reference at (or within 1° of)
            0° has a finite relative error, ``e_i / 1°`` by default.

    Returns:
        ``error / max(max|r|, floor)``; a NaN error gives NaN.

    Raises:
        ValueError: if ``reference`` is empty or ``floor`` not positive.
    """
    r = np.atleast_1d(np.asarray(reference, dtype=float))
    if r.size == 0:
        raise ValueError("reference must not be empty")
    error = float(error)
    if math.isnan(error):
        return math.nan
    if not floor > 0.0:
        raise ValueError(f"floor must be positive, got {floor}")
    return error / max(float(np.max(np.abs(r))), float(floor))


def converged_iteration(
    relative_errors: np.ndarray | Sequence[float], tolerance: float
) -> int | None:
    """First 0-based iteration whose relative error is strictly below ``tolerance``.

    This is the paper's definition (Algorithm 1 stops there). A later iteration may be far
    above ``ε`` again; :func:`sustained_iteration` tells whether the loop *stayed* converged.

    Args:
        relative_errors: one relative error per iteration (NaN never counts as converged).
        tolerance: the required accuracy ``ε`` (e.g. ``0.01`` for 1 %).

    Returns:
        The index of the first converged iteration, or ``None`` if none converged (also for an
        empty sequence).
    """
    rel = np.asarray(relative_errors, dtype=float).ravel()
    hits = np.flatnonzero(rel < tolerance)
    return int(hits[0]) if hits.size else None


def sustained_iteration(
    relative_errors: np.ndarray | Sequence[float], tolerance: float
) -> int | None:
    """First 0-based iteration from which every relative error is strictly below ``tolerance``.

    Args:
        relative_errors: one relative error per iteration (NaN never counts as converged).
        tolerance: the required accuracy ``ε``.

    Returns:
        The smallest ``i`` with ``rel[j] < ε`` for every ``j ≥ i``, or ``None`` if the last
        iteration is not below ``ε`` (also for an empty sequence).
    """
    rel = np.asarray(relative_errors, dtype=float).ravel()
    misses = np.flatnonzero(~(rel < tolerance))
    if rel.size == 0 or (misses.size and misses[-1] == rel.size - 1):
        return None
    return int(misses[-1]) + 1 if misses.size else 0


def steady_state_error(
    reference: np.ndarray | Sequence[float] | float,
    angle: np.ndarray | Sequence[float],
    dt: float,
    window_s: float = STEADY_WINDOW_S,
) -> float:
    """Steady-state error of a step: ``mean |r - θ_t|`` over its last ``window_s`` (deg).

    "Cannot achieve the reference" is an offset that stays once the response has settled;
    the RMS error of the whole iteration (:func:`iteration_error`) mixes that offset with the
    transient, which any step has. The last second of a 3 s step is past the paper's settling
    times (1-2 s), so what is left there is the offset (and the sensor noise: its mean
    absolute value, 0.8 σ, is the floor, 0.2° for σ = 0.25°).

    Args:
        reference: the iteration's reference angles (deg), or the step command as a scalar.
        angle: the ``T`` measured angles after each action (deg), one period ``dt`` apart.
        dt: the control period (s, > 0).
        window_s: the length of the end of the step that is averaged (s, > 0): the last
            ``round(window_s / dt)`` samples (at least one; all of them for a shorter step).

    Returns:
        The mean absolute error over the window; NaN for a reference that varies within the
        iteration (a sine or ramp has no steady state) or a NaN sample in the window.

    Raises:
        ValueError: if ``angle`` is empty or not 1-D, the lengths differ, or ``dt`` or
            ``window_s`` is not positive.
    """
    r, theta = _reference_and_angle(reference, angle)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    if not (math.isfinite(window_s) and window_s > 0):
        raise ValueError(f"window_s must be a positive number of seconds, got {window_s}")
    if np.ptp(r) > 1e-9:
        return math.nan
    k = min(theta.size, max(1, int(round(window_s / dt))))
    return float(np.mean(np.abs(r[-k:] - theta[-k:])))


@dataclass(frozen=True)
class StepInfo:
    """Step-response characteristics of one iteration (NaN where undefined).

    Attributes:
        rise_time_s: time from the last sample below ``rise[0]`` of the step to the first
            sample at or beyond ``rise[1]`` (s).
        settling_time_s: earliest sample time after which the response stays within the
            settling band around the target (s).
        overshoot_pct: largest excursion beyond the target in the step's direction, in % of
            the step size; 0 if none.
    """

    rise_time_s: float = math.nan
    settling_time_s: float = math.nan
    overshoot_pct: float = math.nan


def step_info(
    t: np.ndarray | Sequence[float],
    y: np.ndarray | Sequence[float],
    *,
    y0: float,
    target: float,
    rise: tuple[float, float] = (0.1, 0.9),
    settle: float = 0.05,
    min_step: float = MIN_STEP_DEG,
) -> StepInfo:
    """Rise time, settling time and overshoot of a sampled step response.

    The step command changes at time 0 from angle ``y0`` to ``target``; ``t`` are the sample
    times measured from the command (the first sample is taken one period after it, so with
    ``dt = 0.1`` s, ``t[0] = 0.1``). The implicit point ``(0, y0)`` precedes the samples.
    Progress is ``(y - y0) / Δ`` with ``Δ = target - y0``, so downward steps work alike.

    * Rise time: time of the first sample with progress ``≥ rise[1]`` minus time of the last
      earlier sample with progress ``< rise[0]`` (the implicit point at ``t = 0`` if there is
      none). This sample-based definition gives one period (0.1 s at 10 Hz) for a response
      that jumps past 90 % within the first sample -- the paper's "rise time 0.1 s" -- where a
      first-crossing difference would give 0. NaN if ``rise[1]`` is never reached.
    * Settling time: the earliest sample time after which every later sample satisfies
      ``|y - target| ≤ settle·|Δ|``; ``t[0]`` if settled from the first sample; NaN if the last
      sample is outside the band (it does not settle within the window).
    * Overshoot: ``max((y - target)·sign(Δ)) / |Δ| · 100``, floored at 0.

    Args:
        t: ``T`` increasing sample times from the step command (s).
        y: ``T`` measured angles (deg).
        y0: angle when the command changed (deg).
        target: the commanded angle (deg).
        rise: lower and upper rise fractions, ``0 ≤ rise[0] < rise[1] ≤ 1``.
        settle: half-width of the settling band as a fraction of ``|Δ|``.
        min_step: the least ``|Δ|`` (deg) of a step; a smaller one is a zero-size step (see
            the module docstring).

    Returns:
        A :class:`StepInfo`; all NaN (undefined) for a zero-size step, ``|Δ| < min_step``,
        or if an input is NaN.

    Raises:
        ValueError: for mismatched, empty or non-increasing ``t``/``y``, or invalid
            ``rise``/``settle``.
    """
    t_arr, y_arr = _as_1d("t", t), _as_1d("y", y)
    if t_arr.shape != y_arr.shape:
        raise ValueError(f"t and y must have equal length, got {t_arr.size} and {y_arr.size}")
    if np.any(np.diff(t_arr) <= 0):
        raise ValueError("t must be strictly increasing")
    lo, hi = (float(v) for v in rise)
    if not 0.0 <= lo < hi <= 1.0:
        raise ValueError(f"rise must satisfy 0 <= rise[0] < rise[1] <= 1, got {rise}")
    if not settle > 0.0:
        raise ValueError(f"settle must be positive, got {settle}")
    if not min_step >= 0.0:
        raise ValueError(f"min_step must be >= 0, got {min_step}")
    delta = float(target) - float(y0)
    if not abs(delta) >= min_step or np.isnan(y_arr).any():
        return StepInfo()

    progress = (y_arr - float(y0)) / delta
    reached = np.flatnonzero(progress >= hi)
    if reached.size:
        i_hi = int(reached[0])
        below = np.flatnonzero(progress[:i_hi] < lo)
        t_lo = float(t_arr[below[-1]]) if below.size else 0.0
        rise_time = float(t_arr[i_hi]) - t_lo
    else:
        rise_time = math.nan

    outside = np.flatnonzero(np.abs(y_arr - float(target)) > settle * abs(delta))
    if outside.size == 0:
        settling_time = float(t_arr[0])
    elif outside[-1] == y_arr.size - 1:
        settling_time = math.nan
    else:
        settling_time = float(t_arr[outside[-1] + 1])

    overshoot = max(0.0, float(np.max(progress)) - 1.0) * 100.0
    return StepInfo(rise_time, settling_time, overshoot)


@dataclass(frozen=True)
class RunMetrics:
    """The per-run metrics of docs/metrics.md; field names are the MLflow metric names.

    Attributes:
        mean_tracking_error: mean of the iteration errors ``e_i`` (deg), the paper's Fig. 9.
        final_tracking_error: error of the last iteration (deg).
        converged_iteration: first 0-based iteration with relative error below ``ε``
            (Algorithm 1's stopping rule); ``None`` if never (absent from MLflow, ``null`` in
            ``summary.json``: no sentinel values).
        sustained_iteration: first 0-based iteration from which the relative error stays
            below ``ε`` in every later iteration; ``None`` if never.
        converged: 1 if some iteration reached ``ε`` (``converged_iteration`` is defined), else 0.
        rise_time_s: rise time of the analysed step response (s).
        settling_time_s: settling time of the analysed step response (s).
        overshoot_pct: overshoot of the analysed step response (% of the step).
        compute_time_s: model learning plus policy search wall time (s).
        model_time_s: model learning wall time (s).
        policy_time_s: policy search wall time (s).
        mean_steady_state_error: mean over the iterations of :func:`steady_state_error`
            (deg; iterations without one, a varying segment, are left out; NaN if none has).
    """

    mean_tracking_error: float
    final_tracking_error: float
    converged_iteration: int | None
    sustained_iteration: int | None
    converged: int
    rise_time_s: float
    settling_time_s: float
    overshoot_pct: float
    compute_time_s: float
    model_time_s: float
    policy_time_s: float
    mean_steady_state_error: float = math.nan

    def to_dict(self) -> dict[str, float | int | None]:
        """Plain ``float``/``int`` values keyed by metric name, for JSON and MLflow.

        The iteration indices and ``converged`` are ``int`` (``None`` when never reached);
        NaN stays a float NaN here.
        """
        out: dict[str, float | int | None] = {}
        for key, value in asdict(self).items():
            out[key] = value if key in _INTEGER_METRICS else float(value)
        return out


def summarize(
    errors: np.ndarray | Sequence[float],
    relative_errors: np.ndarray | Sequence[float],
    tolerance: float,
    step: StepInfo,
    model_time_s: float,
    policy_time_s: float,
    steady_state_errors: np.ndarray | Sequence[float] = (),
) -> RunMetrics:
    """Collect the per-run metrics.

    Args:
        errors: one iteration error ``e_i`` per iteration (deg).
        relative_errors: one relative error per iteration.
        tolerance: the required accuracy ``ε``.
        step: step-response characteristics of the analysed iteration (the final one by
            default, chosen by the caller).
        model_time_s: total model-learning wall time (s).
        policy_time_s: total policy-search wall time (s).
        steady_state_errors: one :func:`steady_state_error` per iteration (deg; NaN where
            an iteration has none).

    Returns:
        A :class:`RunMetrics`; the error fields are NaN when there are no iterations.

    Raises:
        ValueError: if ``errors`` and ``relative_errors`` differ in length.
    """
    e = np.asarray(errors, dtype=float).ravel()
    rel = np.asarray(relative_errors, dtype=float).ravel()
    ss = np.asarray(steady_state_errors, dtype=float).ravel()
    if e.size != rel.size:
        raise ValueError(
            f"errors and relative_errors must have equal length, got {e.size} and {rel.size}"
        )
    if ss.size not in (0, e.size):
        raise ValueError(
            f"steady_state_errors must have one value per iteration, got {ss.size} for {e.size}"
        )
    return RunMetrics(
        mean_tracking_error=float(np.mean(e)) if e.size else math.nan,
        final_tracking_error=float(e[-1]) if e.size else math.nan,
        converged_iteration=(first := converged_iteration(rel, tolerance)),
        sustained_iteration=sustained_iteration(rel, tolerance),
        converged=int(first is not None),
        rise_time_s=float(step.rise_time_s),
        settling_time_s=float(step.settling_time_s),
        overshoot_pct=float(step.overshoot_pct),
        compute_time_s=float(model_time_s) + float(policy_time_s),
        model_time_s=float(model_time_s),
        policy_time_s=float(policy_time_s),
        mean_steady_state_error=float(np.mean(ss[np.isfinite(ss)]))
        if np.isfinite(ss).any()
        else math.nan,
    )
