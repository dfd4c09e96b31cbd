"""Tests of pmoloc.metrics on hand-computed responses."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from contract import SECTION8_METRICS

from pmoloc.metrics import (
    MIN_STEP_DEG,
    REFERENCE_FLOOR_DEG,
    RunMetrics,
    StepInfo,
    converged_iteration,
    iteration_error,
    relative_error,
    step_info,
    summarize,
    sustained_iteration,
)

DT = 0.1
T = DT * np.arange(1, 31)  # 3 s of samples, first one period after the command

RUN_KEYS = set(SECTION8_METRICS)


# --- iteration / relative error -----------------------------------------------------------


def test_iteration_error_known_values():
    assert iteration_error([10.0, 10.0, 10.0], [7.0, 10.0, 13.0]) == pytest.approx(math.sqrt(6))
    assert iteration_error(10.0, [7.0, 10.0, 13.0]) == pytest.approx(math.sqrt(6))
    assert iteration_error([1.0, 2.0], [1.0, 2.0]) == 0.0


def test_iteration_error_rejects_bad_shapes():
    with pytest.raises(ValueError, match="equal length"):
        iteration_error([1.0, 2.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="empty"):
        iteration_error([], [])
    with pytest.raises(ValueError, match="1-D"):
        iteration_error(np.zeros((2, 2)), np.zeros((2, 2)))


def test_relative_error():
    assert relative_error(2.0, [-40.0, 10.0]) == pytest.approx(0.05)
    assert relative_error(2.0, 40.0) == pytest.approx(0.05)
    assert math.isnan(relative_error(math.nan, [10.0]))


def test_relative_error_of_a_zero_reference_divides_by_the_floor():
    """A reference at (or near) 0° is divided by REFERENCE_FLOOR_DEG = 1°, never by 0."""
    assert REFERENCE_FLOOR_DEG == 1.0
    assert relative_error(0.5, [0.0, 0.0]) == 0.5  # 0.5° / 1°
    assert relative_error(0.5, [0.0, 0.25]) == 0.5
    assert relative_error(0.0, [0.0]) == 0.0
    assert relative_error(0.5, [0.0], floor=0.5) == 1.0
    assert relative_error(3.0, [2.0]) == 1.5  # above the floor: e / |r|
    with pytest.raises(ValueError, match="floor"):
        relative_error(1.0, [0.0], floor=0.0)


def test_converged_iteration():
    assert converged_iteration([0.5, 0.2, 0.009, 0.005], 0.01) == 2
    assert converged_iteration([0.5, 0.2], 0.01) is None
    assert converged_iteration([0.001], 0.01) == 0
    assert converged_iteration([0.01, math.nan, 0.02], 0.01) is None  # strictly below
    assert converged_iteration([], 0.01) is None


@pytest.mark.parametrize(
    ("rel", "first", "sustained"),
    [
        ([0.5, 0.2, 0.009, 0.005], 2, 2),  # converges and stays
        ([0.0056, 0.3875, 0.004, 0.003], 0, 2),  # B: a hit, a relapse, then stays
        ([0.001, 0.002, 0.003], 0, 0),  # below from the first iteration
        ([0.5, 0.005, 0.5], 1, None),  # hit once, ends above: never sustained
        ([0.005, 0.5, 0.005, 0.5, 0.005], 0, 4),  # only the last one counts as sustained
        ([0.01, 0.009], 1, 1),  # strictly below: 0.01 is not
        ([0.005, math.nan, 0.005], 0, 2),  # NaN breaks a run of hits
        ([0.5, 0.2], None, None),
        ([], None, None),
    ],
)
def test_first_hit_and_sustained_convergence(rel, first, sustained):
    assert converged_iteration(rel, 0.01) == first
    assert sustained_iteration(rel, 0.01) == sustained
    m = summarize([1.0] * len(rel), rel, 0.01, StepInfo(), 0.0, 0.0)
    assert (m.converged_iteration, m.sustained_iteration) == (first, sustained)
    assert m.converged == (first is not None)
    assert sustained is None or (first is not None and first <= sustained)


# --- step_info ----------------------------------------------------------------------------


def test_first_order_discrete_response():
    # y_k = 50 (1 - a^k), a = 0.5: progress 0.5, 0.75, 0.875, 0.9375, 0.96875, ...
    a, target = 0.5, 50.0
    y = target * (1 - a ** np.arange(1, T.size + 1))
    info = step_info(T, y, y0=0.0, target=target)
    # progress < 10 % only at the implicit point t = 0; first >= 90 % at k = 4 (t = 0.4)
    assert info.rise_time_s == pytest.approx(0.4)
    # |y - target| = 50 * 0.5^k <= 2.5 first at k = 5 (0.5^5 = 0.03125), then for ever
    assert info.settling_time_s == pytest.approx(0.5)
    assert info.overshoot_pct == 0.0


def test_slow_first_order_rise_starts_after_ten_percent():
    # progress 1 - 0.95^k: below 10 % for k <= 2 (0.0975), >= 90 % first at k = 45
    t = DT * np.arange(1, 101)
    y = 40.0 * (1 - 0.95 ** np.arange(1, 101))
    info = step_info(t, y, y0=0.0, target=40.0)
    assert info.rise_time_s == pytest.approx(4.5 - 0.2)


def test_known_overshoot_then_settles():
    y0, target = 20.0, 70.0  # Δ = 50
    y = np.full(T.size, target)
    y[:3] = [40.0, 60.0, target + 0.1 * 50.0]  # 10 % overshoot at t = 0.3
    info = step_info(T, y, y0=y0, target=target)
    assert info.overshoot_pct == pytest.approx(10.0)
    assert info.settling_time_s == pytest.approx(0.4)  # outside the ±2.5° band last at 0.3
    # progress 0.4, 0.8, 1.1: last < 10 % is t = 0, first >= 90 % at t = 0.3
    assert info.rise_time_s == pytest.approx(0.3)


def test_downward_step():
    y0, target = 100.0, 40.0  # Δ = -60
    y = np.full(T.size, target)
    y[:4] = [80.0, 50.0, 37.0, 41.0]  # undershoot of 3° = 5 % of the step
    info = step_info(T, y, y0=y0, target=target)
    assert info.overshoot_pct == pytest.approx(5.0)
    assert info.rise_time_s == pytest.approx(0.3)  # progress 1/3, 5/6, 1.05
    # band ±3°: 37 is exactly on it (inside), 41 inside -> outside last at t = 0.2
    assert info.settling_time_s == pytest.approx(0.3)


def test_one_sample_jump_rises_in_one_period():
    y = np.full(T.size, 80.0)
    info = step_info(T, y, y0=10.0, target=80.0)
    assert info.rise_time_s == pytest.approx(DT)
    assert info.settling_time_s == pytest.approx(T[0])  # settled from the first sample
    assert info.overshoot_pct == 0.0


def test_never_settling_oscillation():
    y = 50.0 + 10.0 * np.cos(np.pi * np.arange(1, T.size + 1))  # ±10° around the target
    info = step_info(T, y, y0=0.0, target=50.0)
    assert math.isnan(info.settling_time_s)
    assert info.overshoot_pct == pytest.approx(20.0)  # 60 vs 50, of a 50° step
    assert info.rise_time_s == pytest.approx(0.2)  # 40° (80 %) at t = 0.1, 60° at t = 0.2


def test_never_reaching_rise_level():
    y = np.full(T.size, 30.0)  # 60 % of the way
    info = step_info(T, y, y0=0.0, target=50.0)
    assert math.isnan(info.rise_time_s)
    assert math.isnan(info.settling_time_s)
    assert info.overshoot_pct == 0.0


def undefined(info: StepInfo) -> bool:
    return all(math.isnan(v) for v in (info.rise_time_s, info.settling_time_s, info.overshoot_pct))


def test_tiny_step_is_undefined():
    assert undefined(step_info(T, np.full(T.size, 5.0), y0=5.0, target=5.0 + 1e-12))


def test_a_zero_size_step_is_undefined_not_a_huge_overshoot():
    """The same command again, 0.48° from where the actuator is (it once gave a
    300.9 % overshoot): below
    MIN_STEP_DEG = 2° no rise, settling or overshoot; from 2° on, defined again."""
    assert MIN_STEP_DEG == 2.0
    rng = np.random.default_rng(0)
    y = 80.0 + rng.normal(0.0, 0.5, T.size)  # noise around the target, 0.48° below it at t=0
    assert undefined(step_info(T, y, y0=79.52, target=80.0))
    assert undefined(step_info(T, y, y0=81.9, target=80.0))  # downwards alike
    defined = step_info(T, y, y0=78.0, target=80.0)  # |Δ| = 2°: a step
    assert not math.isnan(defined.overshoot_pct)
    assert not undefined(step_info(T, y, y0=79.52, target=80.0, min_step=0.1))  # the keyword
    with pytest.raises(ValueError, match="min_step"):
        step_info(T, y, y0=0.0, target=80.0, min_step=-1.0)


def test_step_info_rejects_bad_input():
    with pytest.raises(ValueError, match="equal length"):
        step_info(T, T[:-1], y0=0.0, target=1.0)
    with pytest.raises(ValueError, match="increasing"):
        step_info([0.1, 0.1], [0.0, 1.0], y0=0.0, target=1.0)
    with pytest.raises(ValueError, match="rise"):
        step_info(T, T, y0=0.0, target=1.0, rise=(0.9, 0.1))


# --- summary ------------------------------------------------------------------------------


def test_summarize_and_to_dict_keys():
    errors = [12.0, 4.0, 0.5]
    rel = [0.2, 0.05, 0.008]
    step = StepInfo(rise_time_s=0.1, settling_time_s=1.5, overshoot_pct=4.5)
    m = summarize(errors, rel, 0.01, step, model_time_s=1.25, policy_time_s=1.5)
    assert isinstance(m, RunMetrics)
    d = m.to_dict()
    assert set(d) == RUN_KEYS
    assert d["mean_tracking_error"] == pytest.approx(16.5 / 3)
    assert d["final_tracking_error"] == 0.5
    assert d["converged_iteration"] == 2 and isinstance(d["converged_iteration"], int)
    assert d["compute_time_s"] == pytest.approx(2.75)
    assert (d["rise_time_s"], d["settling_time_s"], d["overshoot_pct"]) == (0.1, 1.5, 4.5)
    assert d["sustained_iteration"] == 2 and d["converged"] == 1
    assert all(type(v) in (float, int) for v in d.values())
    json.dumps(d)


def test_summarize_without_iterations():
    m = summarize([], [], 0.01, StepInfo(), 0.0, 0.0)
    assert math.isnan(m.mean_tracking_error) and math.isnan(m.final_tracking_error)
    assert m.converged_iteration is None and m.sustained_iteration is None
    assert m.converged == 0
    with pytest.raises(ValueError, match="equal length"):
        summarize([1.0], [], 0.01, StepInfo(), 0.0, 0.0)
