"""Tests of pmoloc.references (and a smoke test of pmoloc.analysis.plots)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest

from pmoloc import seeding
from pmoloc.analysis import plots
from pmoloc.errors import ConfigError
from pmoloc.references import RandomSteps, Reference, Steps, Varying, check_range

DT = 0.1


def _kind(seg: np.ndarray) -> str:
    """Classify a segment as constant, linear or sinusoidal from its samples."""
    if np.ptp(seg) < 1e-9:
        return "step"
    d2 = np.diff(seg, 2)
    if np.max(np.abs(d2)) < 1e-9:
        return "ramp"
    # a sampled sinusoid obeys x[k+1] + x[k-1] = 2 cos(ω dt) x[k] + b, with |2 cos(ω dt)| < 2
    a = np.column_stack([seg[1:-1], np.ones(seg.size - 2)])
    coef, *_ = np.linalg.lstsq(a, seg[2:] + seg[:-2], rcond=None)
    if np.max(np.abs(a @ coef - seg[2:] - seg[:-2])) < 1e-8 and abs(coef[0]) < 2.0:
        return "sine"
    return "other"


# --- RandomSteps --------------------------------------------------------------------------


def test_random_steps_lengths_range_and_reproducibility():
    ref = RandomSteps(num_steps=6, step_duration_s=3.0, low=0.0, high=130.0, seed=3)
    segs = ref.segments(DT)
    assert len(segs) == 6
    assert all(s.shape == (30,) and np.ptp(s) == 0.0 for s in segs)
    values = np.array([s[0] for s in segs])
    assert np.all((values >= 0.0) & (values <= 130.0))
    again = RandomSteps(num_steps=6, step_duration_s=3.0, low=0.0, high=130.0, seed=3)
    np.testing.assert_array_equal(values, [s[0] for s in again.segments(DT)])
    other = RandomSteps(num_steps=6, step_duration_s=3.0, low=0.0, high=130.0, seed=4)
    assert not np.array_equal(values, [s[0] for s in other.segments(DT)])
    expected = seeding.rng(3, "reference").uniform(0.0, 130.0, 6)  # the reference stream
    np.testing.assert_allclose(values, expected)
    assert ref.name == "random_steps" and isinstance(ref, Reference)


@pytest.mark.parametrize(("duration", "dt", "n"), [(3.0, 0.1, 30), (0.1, 0.1, 1), (1.04, 0.1, 10)])
def test_segment_length_is_rounded(duration, dt, n):
    assert RandomSteps(2, duration, 10.0, 20.0).segments(dt)[0].size == n


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"num_steps": 0}, "reference.num_steps"),
        ({"num_steps": 2.5}, "reference.num_steps"),
        ({"num_steps": 3, "step_duration_s": 0.0}, "reference.step_duration_s"),
        ({"num_steps": 3, "low": 50.0, "high": 50.0}, "reference.high"),
        ({"num_steps": 3, "low": float("nan")}, "reference.low"),
        ({"num_steps": 3, "seed": -1}, "reference.seed"),
    ],
)
def test_random_steps_argument_validation(kwargs, key):
    with pytest.raises(ConfigError) as err:
        RandomSteps(**kwargs)
    assert err.value.key == key and key in str(err.value)


def test_duration_shorter_than_dt_is_rejected():
    with pytest.raises(ConfigError, match="reference.step_duration_s"):
        Steps([10.0], step_duration_s=0.05).segments(DT)


def test_random_steps_range_check_names_the_key():
    RandomSteps(3, low=0.0, high=130.0).validate(0.0, 130.0)
    with pytest.raises(ConfigError) as err:
        RandomSteps(3, low=0.0, high=160.0).validate(0.0, 130.0)
    assert err.value.key == "reference.high"
    with pytest.raises(ConfigError) as err:
        RandomSteps(3, low=-5.0, high=100.0).validate(0.0, 130.0)
    assert err.value.key == "reference.low"


# --- Steps --------------------------------------------------------------------------------


def test_steps_values_and_lengths():
    ref = Steps([66.3, 114.6, 25.9], step_duration_s=2.0)
    segs = ref.segments(DT)
    assert [s.size for s in segs] == [20, 20, 20]
    np.testing.assert_array_equal([s[0] for s in segs], [66.3, 114.6, 25.9])
    assert all(np.ptp(s) == 0.0 for s in segs)
    assert ref.name == "steps"


def test_steps_validation():
    with pytest.raises(ConfigError, match="reference.values"):
        Steps([])
    with pytest.raises(ConfigError) as err:
        Steps([10.0, 140.0]).validate(0.0, 130.0)
    assert err.value.key == "reference.values"


def test_check_range_on_segments():
    segs = [np.full(3, 10.0), np.array([20.0, 140.0])]
    with pytest.raises(ConfigError) as err:
        check_range(segs, 0.0, 130.0)
    assert err.value.key == "reference.high" and "140" in str(err.value)
    with pytest.raises(ConfigError) as err:
        check_range(np.array([-1.0, 5.0]), 0.0, 130.0, key="reference.values")
    assert err.value.key == "reference.values"
    check_range(segs, 0.0, 140.0)


# --- Varying ------------------------------------------------------------------------------


def test_varying_contains_steps_sines_and_ramps():
    ref = Varying(low=0.0, high=160.0, seed=1)
    segs = ref.segments(DT)
    kinds = [_kind(s) for s in segs]
    assert kinds == list(ref.kinds)
    assert {"step", "sine", "ramp"} <= set(kinds)
    assert kinds.count("step") == 4 and kinds.count("sine") == 3 and kinds.count("ramp") == 3
    total_s = sum(s.size for s in segs) * DT
    assert 30.0 <= total_s <= 50.0
    allv = np.concatenate(segs)
    assert allv.min() >= 0.0 and allv.max() <= 160.0


def test_varying_shapes_vary_and_are_seeded():
    segs = Varying(low=0.0, high=160.0, seed=2).segments(DT)
    steps, sines, ramps = segs[:4], segs[4:7], segs[7:]
    assert len({s.size for s in steps}) > 1 or len({s[0] for s in steps}) > 1
    assert all(2.0 - 1e-9 <= s.size * DT <= 4.0 + 1e-9 for s in steps)
    slopes = [abs(s[1] - s[0]) / DT for s in ramps]
    assert len(set(np.round(slopes, 6))) == 3 and max(slopes) <= 40.0 + 1e-9
    assert any(s[-1] > s[0] for s in ramps) and any(s[-1] < s[0] for s in ramps)
    amplitudes = [np.ptp(s) / 2 for s in sines]
    assert all(a <= 40.0 + 1e-9 for a in amplitudes) and len(set(np.round(amplitudes, 6))) == 3
    again = Varying(low=0.0, high=160.0, seed=2).segments(DT)
    assert all(np.array_equal(a, b) for a, b in zip(segs, again, strict=True))


def test_varying_validation():
    with pytest.raises(ConfigError, match="reference.high"):
        Varying(low=10.0, high=5.0)
    with pytest.raises(ConfigError, match="reference.num_sines"):
        Varying(num_sines=-1)
    with pytest.raises(ConfigError, match="reference.high"):
        Varying(low=0.0, high=170.0).validate(0.0, 160.0)


# --- plots smoke test ---------------------------------------------------------------------


def _run(seed: int) -> dict[str, np.ndarray]:
    segs = RandomSteps(3, 1.0, 10.0, 100.0, seed=seed).segments(DT)
    ref = np.concatenate(segs)
    t = DT * np.arange(1, ref.size + 1)
    angle = ref + np.random.default_rng(seed).normal(0.0, 1.0, ref.size)
    errors = np.array(
        [np.sqrt(np.mean((a - b) ** 2)) for a, b in zip(segs, np.split(angle, 3), strict=True)]
    )
    return {"t": t, "reference": ref, "angle": angle, "errors": errors}


def test_plots_return_figures():
    run = _run(0)
    iteration = np.repeat(np.arange(3), 10)
    fig = plots.tracking_figure(
        run["t"],
        run["reference"],
        run["angle"],
        run["angle"] * 0.8,
        run["angle"] * 0.9,
        run["errors"],
        title="smoke",
        iteration=iteration,
    )
    assert len(fig.axes) == 3
    plt.close(fig)
    runs = {"PMOLOC": _run(0), "PILCO": _run(1)}
    for run in runs.values():
        run.update(pressure=run["angle"] * 0.8, u=run["angle"] * 0.9)
    errors = {label: np.stack([run["errors"], run["errors"] + 1.0]) for label, run in runs.items()}
    fig = plots.seeds_figure(runs, errors, title="cmp")
    assert len(fig.axes) == 2
    fig = plots.seeds_figure(runs, errors, panels=True, pressure=True, blocked_above=30.0)
    assert len(fig.axes) == 4  # two angle panels, pressure, error
    assert fig.axes[-1].lines[0].get_xdata()[0] == 0  # iterations counted from 0
    with pytest.raises(ValueError, match="samples like t"):
        plots.tracking_figure([0.1, 0.2], [1.0], [1.0, 2.0], [1.0, 2.0], [1.0, 2.0], [1.0])
