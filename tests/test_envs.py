"""The Gymnasium environment ``pmoloc/SoftActuator-v0`` (``pmoloc/integrations/envs.py``)."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from pmoloc.integrations.envs import ENV_ID, SoftActuatorEnv, use_threads  # registers ENV_ID
from pmoloc.metrics import iteration_error
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim
from pmoloc.references import RandomSteps, Steps

#: check_env's advice for RL agents; the action is the valve command in kPa on purpose
NORMALISED_ACTION_ADVICE = "we recommend using a symmetric and normalized space"
ROOT = Path(__file__).resolve().parents[1]


def episode(env: gym.Env, seed: int, policy=None) -> list[tuple]:
    """Every step's ``(obs, reward, terminated, truncated, info)`` of one episode."""
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    steps = [(obs, 0.0, False, False, info)]
    while not (steps[-1][2] or steps[-1][3]):
        action = env.action_space.sample() if policy is None else policy(steps[-1][0])
        steps.append(env.step(action))
    return steps


def constant(u: float):
    return lambda obs: np.array([u], np.float32)


def test_check_env_passes_with_only_the_action_scale_advice() -> None:
    env = gym.make(ENV_ID, actuator="B", seed=3)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    others = [str(w.message) for w in caught if NORMALISED_ACTION_ADVICE not in str(w.message)]
    assert others == []


def test_registered_on_import_and_made_by_id() -> None:
    env = gym.make(ENV_ID, actuator="B", seed=0, reference_kwargs={"num_steps": 2})
    assert env.spec.id == ENV_ID and isinstance(env.unwrapped, SoftActuatorEnv)
    assert env.unwrapped.bounds == {"u_min": 0.0, "u_max": 150.0, "x_min": 0.0, "x_max": 160.0}
    assert env.action_space == gym.spaces.Box(0.0, 150.0, (1,), np.float32)
    box = env.observation_space
    assert box.dtype == np.float32 and box.shape == (3,)
    np.testing.assert_array_equal(box.low, [-10, 0, 0])
    np.testing.assert_array_equal(box.high, [170, 150, 160])
    steps = episode(env, seed=0)
    assert len(steps) - 1 == 2 * 30 and steps[-1][3] and not steps[-1][2]


@pytest.mark.process
def test_import_is_light_and_idempotent() -> None:
    code = (
        "import importlib, sys, pmoloc.integrations.envs as e; importlib.reload(e); "
        "print(sorted({'torch', 'mlflow', 'gpytorch'} & set(sys.modules)))"
    )  # a second registration would warn "Overriding environment ..." (a UserWarning)
    cmd = [sys.executable, "-W", "error::UserWarning", "-c", code]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.process
def test_threads_change_only_when_asked() -> None:
    """Importing the env (and making one) leaves torch's thread count as torch set it;
    :func:`pmoloc.integrations.envs.use_threads` sets it, for torch and the BLAS, and returns the
    old one."""
    code = (
        "import os, torch, gymnasium as gym; default = torch.get_num_threads(); "
        "import pmoloc.integrations.envs as e; env = gym.make(e.ENV_ID); env.reset(seed=0); "
        "same = torch.get_num_threads() == default; before = e.use_threads(1); "
        "from threadpoolctl import threadpool_info; "
        "blas = {i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas'}; "
        "print(same, before == default, torch.get_num_threads(), sorted(blas))"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env["OMP_NUM_THREADS"] = "3"  # torch's default here: 3, whatever the machine's cores
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
    ).stdout.split(maxsplit=3)
    assert out[:3] == ["True", "True", "1"] and out[3].strip() in ("[1]", "[]"), out
    with pytest.raises(ValueError, match="threads.*expected an integer >= 1, got 0"):
        use_threads(0)


def test_seeded_random_episodes_repeat_and_differ() -> None:
    env = gym.make(ENV_ID, actuator="A", reference_kwargs={"num_steps": 3})
    a, b, c = episode(env, 7), episode(env, 7), episode(env, 8)
    assert len(a) == len(b) == 1 + 3 * 30
    for sa, sb in zip(a, b, strict=True):
        np.testing.assert_array_equal(sa[0], sb[0])
        assert sa[1:4] == sb[1:4]
        assert sa[4].keys() == sb[4].keys()
        for key in sa[4]:
            np.testing.assert_array_equal(sa[4][key], sb[4][key])
    assert not np.array_equal(a[1][0], c[1][0])  # other noise, other reference
    assert a[0][0][2] != c[0][0][2]


def test_reset_seed_gives_run_py_reference_and_noise() -> None:
    env = SoftActuatorEnv("A")
    obs, info = env.reset(seed=5)
    ref = RandomSteps(10, 3.0, 0.0, 130.0, seed=5).segments(0.1)
    assert len(env.segments) == 10
    for got, want in zip(env.segments, ref, strict=True):
        np.testing.assert_array_equal(got, want)
    y = SoftActuatorSim(ACTUATORS["A"], seed=5).reset()
    assert (info["angle"], info["pressure"]) == (y[0], y[1])
    np.testing.assert_array_equal(obs, np.float32([y[0], 0.0 if y[1] < 0 else y[1], ref[0][0]]))


def test_info_reward_and_metrics() -> None:
    env = SoftActuatorEnv("A", reference="steps", reference_kwargs={"values": [40, 90]})
    steps = episode(env, 0, policy=lambda obs: np.array([obs[2] * 0.8 + 0.3], np.float32))
    infos = [s[4] for s in steps[1:]]
    assert [i["iteration"] for i in infos] == [0] * 30 + [1] * 30
    np.testing.assert_allclose([i["t"] for i in infos], 0.1 * np.arange(1, 61))
    for (obs, reward, *_), info in zip(steps[1:], infos, strict=True):
        e = (info["angle"] - info["reference"]) / 130.0
        assert reward == pytest.approx(-(1 - math.exp(-0.5 * e**2 / 0.1**2)), abs=1e-12)
        assert info["error"] == info["reference"] - info["angle"]
        assert info["u_applied"] == round(info["u_applied"]) and 0 <= info["u_applied"] <= 120
        assert obs[0] == np.float32(info["angle"])
    assert [s[0][2] for s in steps[:-1]] == [40.0] * 30 + [90.0] * 30  # the next action's target
    want = [
        iteration_error(r, [i["angle"] for i in infos if i["reference"] == r]) for r in (40, 90)
    ]
    np.testing.assert_allclose(infos[-1]["tracking_errors"], want)
    np.testing.assert_allclose(infos[-1]["relative_errors"], np.array(want) / [40, 90])
    wide = SoftActuatorEnv("A", reference="steps", reference_kwargs={"values": [40]}, sigma_c=1.0)
    wide.reset(seed=0)
    narrow = SoftActuatorEnv("A", reference="steps", reference_kwargs={"values": [40]})
    narrow.reset(seed=0)
    assert wide.step(np.float32([0]))[1] > narrow.step(np.float32([0]))[1]  # σc configurable


def test_terminated_beyond_the_safety_bound() -> None:
    env = gym.make(ENV_ID, actuator="A", x_max=20.0, safety_margin_deg=5.0)
    steps = episode(env, 0, policy=constant(120.0))
    obs, _, terminated, truncated, info = steps[-1]
    assert terminated and not truncated and len(steps) - 1 < 30  # within the first iteration
    assert info["angle"] > 25.0 and obs[0] == np.float32(25.0)  # clipped to the Box
    assert info["tracking_errors"].size == 0  # no iteration completed
    assert all(s[0][0] <= 25.0 for s in steps[:-1]) and not any(s[2] for s in steps[:-1])


def test_pmoloc_controller_tracks_on_the_env() -> None:
    """Algorithm 1 on the env: 120 random transitions, then learn before every iteration."""
    from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController

    env = gym.make(ENV_ID, actuator="A", reference_kwargs={"num_steps": 5})
    bounds = env.unwrapped.bounds
    ctrl = PmolocController(PmolocConfig(**bounds, seed=0))
    rng = np.random.default_rng(0)
    X, U, Y = [], [], []
    obs, _ = env.reset(seed=1000)  # the initial batch: one episode of random actions
    for _ in range(120):
        nxt, *_, info = env.step(np.float32([rng.uniform(bounds["u_min"], bounds["u_max"])]))
        X, U, Y = X + [obs[:2]], U + [[info["u_applied"]]], Y + [nxt[:2]]
        obs = nxt
    obs, _ = env.reset(seed=0)
    for segment in env.unwrapped.segments:
        ctrl.learn(np.array(X, float), np.array(U, float), np.array(Y, float))
        ctrl.begin_iteration(segment)
        for _ in segment:
            decision = ctrl.act(obs[:2].astype(float), float(obs[2]))
            nxt, _, terminated, truncated, info = env.step(np.float32([decision.u]))
            X, U, Y = X + [obs[:2]], U + [[info["u_applied"]]], Y + [nxt[:2]]
            obs = nxt
    assert truncated and not terminated
    errors = info["tracking_errors"]
    # measured 2.71 deg (run_closed_loop on the same reference and noise: 2.62 deg)
    assert errors.shape == (5,) and errors.mean() < 4.0, errors


def test_block_angle_and_unit_change_the_dynamics() -> None:
    kw = {"reference": "steps", "reference_kwargs": {"values": [60.0]}}
    final = {}
    for name, extra in {"free": {}, "blocked": {"block_angle": 30.0}, "unit": {"unit": 1}}.items():
        final[name] = episode(SoftActuatorEnv("A", **kw, **extra), 0, constant(100.0))[-1][4]
    assert final["blocked"]["angle"] < final["free"]["angle"] - 20.0
    assert abs(final["unit"]["angle"] - final["free"]["angle"]) > 1.0
    blocked = SoftActuatorEnv("A", block_angle=30.0).plant
    assert blocked.block_angle == 30.0
    assert SoftActuatorEnv("A", unit=1).plant.physics == ACTUATORS["A"].unit(1)


def test_actuator_from_physics_or_yaml_and_reference_objects() -> None:
    physics = dataclasses.replace(ACTUATORS["A"], theta_max=100.0)
    env = SoftActuatorEnv(physics, reference=Steps([50.0], 1.0))
    assert env.bounds == {"u_min": 0.0, "u_max": 120.0, "x_min": 0.0, "x_max": 100.0}
    assert len(episode(env, 0)) == 1 + 10
    yaml_env = SoftActuatorEnv(str(ROOT / "conf" / "actuator" / "C.yaml"))
    assert yaml_env.plant.physics == ACTUATORS["C"] and yaml_env.bounds["x_max"] == 160.0
    varying = SoftActuatorEnv("C", reference="varying")
    varying.reset(seed=2)
    assert len(varying.segments) == 10


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"actuator": "Z"}, "actuator"),
        ({"actuator": 3}, "actuator"),
        ({"unit": -1}, "unit"),
        ({"unit": 1.5}, "unit"),
        ({"block_angle": float("nan")}, "block_angle"),
        ({"block_stiffness": -1.0}, "block_stiffness"),
        ({"dt": 0.0123}, "dt"),
        ({"reference": "sines"}, "reference"),
        ({"reference_kwargs": {"num_steps": 0}}, "reference_kwargs.num_steps"),
        ({"reference_kwargs": {"seed": 1}}, "reference_kwargs.seed"),
        ({"reference_kwargs": {"colour": 1}}, "reference_kwargs.colour"),
        ({"reference_kwargs": {"high": 500.0}}, "reference_kwargs.high"),
        ({"reference": "steps"}, "reference_kwargs.values"),
        ({"reference": "steps", "reference_kwargs": {"values": [200]}}, "reference_kwargs.values"),
        ({"reference": Steps([10.0]), "reference_kwargs": {"values": [1]}}, "reference_kwargs"),
        ({"sigma_c": 0.0}, "sigma_c"),
        ({"sigma_c": "wide"}, "sigma_c"),
        ({"u_min": float("inf")}, "u_min"),
        ({"safety_margin_deg": -1.0}, "safety_margin_deg"),
        ({"u_max": 1000.0}, "u_max"),
        ({"x_max": -5.0}, "x_max"),
        ({"seed": -1}, "seed"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_bad_kwargs_name_the_kwarg(kwargs: dict, key: str) -> None:
    with pytest.raises(ValueError, match=rf"config error: {key}: "):
        SoftActuatorEnv(**kwargs)


def test_bad_kwargs_through_make() -> None:
    with pytest.raises(ValueError, match="config error: unit: "):
        gym.make(ENV_ID, actuator="A", unit=-2)


def test_bad_actions_and_step_before_reset() -> None:
    env = SoftActuatorEnv("A")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.float32([1.0]))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.float32([np.nan]))
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"x": 1})
    for _ in range(len(np.concatenate(env.segments))):
        *_, truncated, _ = env.step(np.float32([10.0]))
    assert truncated
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.float32([1.0]))


def test_numpy_integers_are_accepted() -> None:
    env = SoftActuatorEnv("A", unit=np.int64(1), seed=np.int64(4))
    assert env.plant.physics == ACTUATORS["A"].unit(1)
    assert env.reset()[1]["reference"] == SoftActuatorEnv("A", seed=4).reset()[1]["reference"]
