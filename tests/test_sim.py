"""Tests of the physical simulator (``pmoloc.plants.sim``, docs/plants.md)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pmoloc.errors import ConfigError, PlantFault
from pmoloc.plants.sim import ACTUATORS, ActuatorPhysics, SoftActuatorSim
from pmoloc.types import Plant

NAMES = sorted(ACTUATORS)


def quiet(physics: ActuatorPhysics, **changes: float) -> ActuatorPhysics:
    """The same actuator without sensor noise (and with ``changes``)."""
    return dataclasses.replace(physics, angle_noise=0.0, pressure_noise=0.0, **changes)


def hold(sim: SoftActuatorSim, u: float, seconds: float) -> np.ndarray:
    """Hold ``u`` for ``seconds``; return the measured states, ``T x nx``."""
    return np.array([sim.step(u) for _ in range(round(seconds / sim.dt))])


def pressure_for(sim: SoftActuatorSim, angle: float) -> float:
    """Bisection on the (monotone) static curve: the pressure whose static angle is ``angle``."""
    lo, hi = 0.0, sim.physics.p_max
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if sim.static_angle(mid) < angle else (lo, mid)
    return 0.5 * (lo + hi)


@pytest.mark.parametrize("name", NAMES)
def test_static_curve_is_monotone_and_matches_steady_state(name: str) -> None:
    sim = SoftActuatorSim(quiet(ACTUATORS[name]))
    sim.reset()
    pressures = np.arange(0.0, sim.physics.p_max + 1, 10.0)
    steady = np.array([hold(sim, p, 6.0)[-1, 0] for p in pressures])
    assert np.all(np.diff(steady) >= 0)
    assert np.all(np.diff(steady[pressures > sim.physics.p0 + 10]) > 1.0)
    expected = [sim.static_angle(p) for p in pressures]
    np.testing.assert_allclose(steady, expected, atol=0.2)
    assert steady[0] == pytest.approx(0.0, abs=1e-9)
    assert 0.95 * sim.physics.theta_max < steady[-1] <= sim.physics.theta_max
    dense = [sim.static_angle(p) for p in np.linspace(0, sim.physics.p_max, 500)]
    assert np.all(np.diff(dense) >= 0)


def test_curve_shape_convex_saturating_linear() -> None:
    mid = {n: SoftActuatorSim(ACTUATORS[n]) for n in NAMES}
    chord = {n: 0.5 * s.static_angle(s.physics.p_max) for n, s in mid.items()}
    half = {n: s.static_angle(0.5 * s.physics.p_max + 0.5 * s.physics.p0) for n, s in mid.items()}
    assert half["A"] < chord["A"] and half["C"] < chord["C"]  # c < 0: convex
    assert half["B"] > chord["B"]  # c > 0: saturating
    linear = ActuatorPhysics(
        p_max=100,
        p0=0,
        theta_max=100,
        curve=1e-12,
        hysteresis_thresholds=[],
        hysteresis_weights=[],
        tau_valve=0.03,
        tau_mech=0.04,
        creep_fraction=0.0,
        tau_creep=1.0,
        angle_noise=0.0,
        pressure_noise=0.0,
    )
    sim = SoftActuatorSim(linear)
    assert [sim.static_angle(p) for p in (0, 25, 50, 100)] == pytest.approx([0, 25, 50, 100])


@pytest.mark.parametrize("name", NAMES)
def test_hysteresis_loop_unloading_above_loading(name: str) -> None:
    # Creep off, so the loop is the rate-independent Prandtl-Ishlinskii one; 1 kPa per 0.5 s.
    physics = quiet(ACTUATORS[name], creep_fraction=0.0)
    sim = SoftActuatorSim(physics)
    sim.reset()
    grid = np.arange(0, int(physics.p_max) + 1)
    up = {int(p): hold(sim, p, 0.5)[-1, 0] for p in grid}
    down = {int(p): hold(sim, p, 0.5)[-1, 0] for p in grid[::-1]}
    p = int(physics.p_max // 2)
    width = down[p] - up[p]
    # Unloading p_e = p + 3/2 Σwr is the loading p_e of a pressure 2 Σwr higher.
    swr = np.dot(physics.hysteresis_weights, physics.hysteresis_thresholds)
    expected = sim.static_angle(p + 2 * swr) - sim.static_angle(p)
    assert width == pytest.approx(expected, abs=0.1)
    assert width > 3.0  # measured: A 7.6°, B 4.7°, C 10.3° at p_max / 2
    assert all(down[int(q)] >= up[int(q)] - 1e-9 for q in grid)


@pytest.mark.parametrize("name", NAMES)
def test_creep_after_pressure_step(name: str) -> None:
    physics = quiet(ACTUATORS[name])
    sim = SoftActuatorSim(physics)
    sim.reset()
    u = round(pressure_for(sim, physics.theta_max / 2))
    angle = hold(sim, u, 3.0)[:, 0]
    final = sim.static_angle(u)
    rise = angle[29] - angle[4]  # samples at t = 3.0 s and t = 0.5 s
    f, tau = physics.creep_fraction, physics.tau_creep
    assert rise == pytest.approx(f * final * (math.exp(-0.5 / tau) - math.exp(-3 / tau)), rel=0.1)
    assert 0.3 * f * final < rise < f * final
    assert np.all(np.diff(angle[4:]) > 0)


def test_blocking_lowers_angle_above_block_and_keeps_targets_reachable() -> None:
    physics = quiet(ACTUATORS["A"])
    free = SoftActuatorSim(physics)
    blocked = SoftActuatorSim(physics, block_angle=30.0)  # default block_stiffness = 1
    for p in np.linspace(0, physics.p_max, 121):
        f, b = free.static_angle(p), blocked.static_angle(p)
        assert b <= f + 1e-12
        if f < 20.0:
            assert b == pytest.approx(f, abs=0.01)
        if f > 45.0:  # softplus corner: error <= ½ w exp(-(f - 30) / w) < 1e-3
            assert b == pytest.approx(30.0 + (f - 30.0) / 2.0, abs=1e-3)
    assert blocked.static_angle(physics.p_max) > 75.0  # ≈ 78.6°: 70° reachable with margin
    blocked.reset()
    for target in (50.0, 70.0):
        u = round(pressure_for(blocked, target))
        assert u <= physics.p_max
        assert hold(blocked, u, 8.0)[-1, 0] == pytest.approx(target, abs=1.0)
    stiff = SoftActuatorSim(physics, block_angle=30.0, block_stiffness=3.0)
    assert stiff.static_angle(physics.p_max) < blocked.static_angle(physics.p_max)


def test_fabrication_units_reproducible_and_distinct() -> None:
    nominal = ACTUATORS["A"]
    units = [nominal.unit(k) for k in range(20)]
    assert nominal.unit(1) == units[1]
    assert len(set(units)) == 20 and nominal not in units
    for u in units:
        assert abs(u.theta_max / nominal.theta_max - 1) <= 0.07
        assert abs(u.p0 - nominal.p0) <= 3.0 and abs(u.curve - nominal.curve) <= 0.2
        ratio = np.divide(u.hysteresis_weights, nominal.hysteresis_weights)
        assert np.all(np.abs(ratio - 1) <= 0.2)
        for tau in ("tau_valve", "tau_mech", "tau_creep"):
            assert abs(getattr(u, tau) / getattr(nominal, tau) - 1) <= 0.15
        assert abs(u.sensor_gain) <= 0.02 and u.sensor_gain != 0.0
    angles = [SoftActuatorSim(u).static_angle(80.0) for u in units[:3]]
    assert min(abs(a - b) for i, a in enumerate(angles) for b in angles[i + 1 :]) > 0.1
    with pytest.raises(ConfigError) as err:
        nominal.unit(-1)
    assert err.value.key == "plant.unit"


def test_reset_reproducible_and_seeds_differ() -> None:
    commands = np.random.default_rng(5).uniform(0, 120, 300)  # crosses a noise-buffer refill
    sim = SoftActuatorSim(ACTUATORS["A"], seed=3)

    def run(plant: SoftActuatorSim) -> np.ndarray:
        return np.array([plant.reset()] + [plant.step(u) for u in commands])

    first, second = run(sim), run(sim)
    np.testing.assert_array_equal(first, second)
    other = run(SoftActuatorSim(ACTUATORS["A"], seed=4))
    assert not np.allclose(first, other)
    true = SoftActuatorSim(quiet(ACTUATORS["A"]))
    truth = run(true)
    noise = first - truth
    assert np.std(noise[:, 0]) == pytest.approx(0.25, rel=0.2)
    assert np.std(noise[:, 1]) == pytest.approx(0.3, rel=0.2)
    assert true.true_angle == pytest.approx(truth[-1, 0]) and true.true_pressure == truth[-1, 1]


def test_sensor_gain_and_bias() -> None:
    sim = SoftActuatorSim(quiet(ACTUATORS["B"], sensor_gain=0.1, sensor_bias=2.0))
    assert sim.reset()[0] == pytest.approx(2.0)
    x = hold(sim, 90.0, 1.0)[-1]
    assert x[0] == pytest.approx(1.1 * sim.true_angle + 2.0)


@pytest.mark.parametrize(("u", "same_as"), [(200.0, 120.0), (50.4, 50.0), (50.6, 51.0), (-7, 0)])
def test_valve_rounds_and_clips(u: float, same_as: float) -> None:
    sim = SoftActuatorSim(quiet(ACTUATORS["A"]))
    sim.reset()
    a = hold(sim, u, 2.0)
    sim.reset()
    np.testing.assert_array_equal(a, hold(sim, same_as, 2.0))
    assert sim.true_pressure == pytest.approx(same_as, abs=1e-6)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "high"])
def test_non_finite_command_is_a_plant_fault(bad: object) -> None:
    sim = SoftActuatorSim(ACTUATORS["C"])
    with pytest.raises(PlantFault):
        sim.step(bad)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("p_max", 0.0),
        ("theta_max", -1.0),
        ("tau_valve", 0.0),
        ("tau_mech", -0.1),
        ("tau_creep", 0.0),
        ("p0", -1.0),
        ("p0", 120.0),
        ("hysteresis_weights", (0.1, 0.1)),
        ("hysteresis_weights", (0.1, -0.1, 0.1)),
        ("hysteresis_weights", (0.4, 0.4, 0.3)),
        ("hysteresis_thresholds", (4.0, -10.0, 20.0)),
        ("creep_fraction", 1.0),
        ("creep_fraction", -0.1),
        ("angle_noise", -0.1),
        ("pressure_noise", -1.0),
        ("curve", float("nan")),
        ("sensor_gain", -1.0),
        ("theta_max", "big"),
    ],
)
def test_physics_validation_names_the_key(field: str, value: object) -> None:
    with pytest.raises(ConfigError) as err:
        dataclasses.replace(ACTUATORS["A"], **{field: value})
    assert err.value.key == f"actuator.physics.{field}"
    assert f"actuator.physics.{field}" in str(err.value)


def test_physics_accepts_lists() -> None:
    physics = dataclasses.replace(
        ACTUATORS["A"], hysteresis_thresholds=[4, 10, 20], hysteresis_weights=[0.1, 0.1, 0.1]
    )
    assert physics == ACTUATORS["A"]
    assert isinstance(physics.hysteresis_thresholds, tuple)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"dt": 0.1, "substep": 0.003}, "plant.dt"),
        ({"dt": 0.0}, "plant.dt"),
        ({"substep": -0.005}, "plant.substep"),
        ({"block_stiffness": -1.0}, "plant.block_stiffness"),
        ({"block_smoothing": 0.0}, "plant.block_smoothing"),
        ({"block_angle": float("nan")}, "plant.block_angle"),
    ],
)
def test_sim_validation_names_the_key(kwargs: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        SoftActuatorSim(ACTUATORS["A"], **kwargs)
    assert err.value.key == key


@pytest.mark.parametrize("name", NAMES)
def test_plant_protocol(name: str) -> None:
    sim = SoftActuatorSim(ACTUATORS[name], name=f"sim:{name}", dt=0.05, substep=0.0025)
    assert isinstance(sim, Plant)
    assert sim.name == f"sim:{name}" and sim.dt == 0.05
    assert sim.u_bounds == (0.0, ACTUATORS[name].p_max)
    x0 = sim.reset()
    assert x0.shape == (2,) and x0.dtype == float and abs(x0[0]) < 2.0
    x = sim.step(40.0)
    assert x.shape == (2,) and np.all(np.isfinite(x))
    state = sim.state_dict()
    assert state["command"] == 40.0 and len(state["play_operators"]) == 3
    sim.close()
    sim.close()
