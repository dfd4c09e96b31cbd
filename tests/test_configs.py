"""Tests of the Hydra configs in ``conf/`` through Hydra's compose API.

The conventions they check are in docs/conventions.md and docs/command-line.md.

Every option of every config group is discovered from ``conf/<group>/*.yaml``, composed,
resolved and built with :func:`pmoloc.config.build.build_experiment`; the defaults are checked
against
Table I of the paper; bad values must raise :class:`pmoloc.errors.ConfigError` naming the key.

A user's own configs live outside ``conf/`` (``python run.py --config-dir my_conf ...``):
with ``PMOLOC_CONFIG_DIRS=my_conf`` (several joined by ``os.pathsep``) every option under
``my_conf/<group>/`` is composed on top of the project's configs and built as well.
"""

from __future__ import annotations

import copy
import functools
import itertools
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException, MissingConfigException
from omegaconf import DictConfig, OmegaConf

from pmoloc.config.build import Experiment, build_experiment, import_target
from pmoloc.config.smoke import SMOKE_INIT_SAMPLES, SMOKE_NUM_STEPS, apply_smoke, check_smoke
from pmoloc.controllers.pmoloc import MAX_CANDIDATES, PmolocController
from pmoloc.errors import ConfigError
from pmoloc.plants.hardware import HardwarePlant
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim
from pmoloc.references import RandomSteps, Steps, Varying
from pmoloc.types import Controller, Plant

CONF_DIR = Path(__file__).resolve().parents[1] / "conf"
#: a user's config folders (what run.py gets as ``--config-dir``), from ``PMOLOC_CONFIG_DIRS``
USER_CONF_DIRS = [
    Path(d).resolve() for d in os.environ.get("PMOLOC_CONFIG_DIRS", "").split(os.pathsep) if d
]
GROUPS = ("actuator", "controller", "plant", "reference", "mlflow")
DEFAULTS = {
    "actuator": "A",
    "controller": "pmoloc",
    "plant": "sim",
    "reference": "random_steps",
    "mlflow": "default",
}
PLANT_TYPES: dict[str, type] = {"sim": SoftActuatorSim, "hardware": HardwarePlant}
# Options that need a value no default can give (building a hardware plant sends nothing; its
# port must be a terminal: /dev/ptmx is one on every Linux, a new pseudo-terminal's master).
REQUIRED = {"plant=hardware": ["plant.port=/dev/ptmx"]}
CONTROLLER_TYPES: dict[str, type] = {"pmoloc": PmolocController}
REFERENCE_TYPES: dict[str, type] = {
    "random_steps": RandomSteps,
    "steps": Steps,
    "varying": Varying,
}


def options(group: str) -> list[str]:
    """The options of a config group: the names of ``conf/<group>/*.yaml``."""
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def compose_cfg(overrides: Sequence[str] = (), hydra_config: bool = False) -> DictConfig:
    """Compose ``conf/config.yaml`` with ``overrides`` (Hydra's command-line syntax)."""
    overrides = list(overrides)
    for option, extra in REQUIRED.items():
        if option in overrides:
            overrides += [e for e in extra if e.split("=")[0] not in "".join(overrides)]
    return copy.deepcopy(_composed(tuple(overrides), hydra_config))  # the caller's to change


@functools.cache
def _composed(overrides: tuple[str, ...], hydra_config: bool) -> DictConfig:
    """Hydra's composition of ``overrides``, once per distinct list in the session (it costs
    ~0.2 s; interpolations stay unresolved, so what they read is read at each use)."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(
            config_name="config", overrides=list(overrides), return_hydra_config=hydra_config
        )


def resolved(overrides: Sequence[str] = ()) -> dict[str, Any]:
    """The composed config, resolved to a plain ``dict`` (what ``run.py`` builds from)."""
    return OmegaConf.to_container(compose_cfg(overrides), resolve=True)


def build(overrides: Sequence[str] = ()) -> Experiment:
    return build_experiment(resolved(overrides))


def check_experiment(exp: Experiment, cfg: dict[str, Any]) -> None:
    """The built objects have the expected types and the reference fits the actuator."""
    for section in ("controller", "plant", "reference"):  # built from their import paths
        assert callable(import_target(cfg[section]["_target_"], f"{section}._target_"))
    plant_name = cfg["plant"]["name"]
    assert isinstance(exp.plant, Plant)
    assert isinstance(exp.plant, PLANT_TYPES.get(plant_name, object))

    ctrl_name = cfg["controller"]["name"]
    assert isinstance(exp.controller, Controller)
    if ctrl_name.startswith("pmoloc"):
        assert isinstance(exp.controller, CONTROLLER_TYPES["pmoloc"])
        assert exp.controller.name == ctrl_name
        assert exp.controller.config.cost == cfg["controller"]["cost"]
        assert exp.controller.config.u_min == exp.actuator.u_min
        assert exp.controller.config.u_max == exp.actuator.u_max

    ref_name = cfg["reference"]["name"]
    assert isinstance(exp.reference, REFERENCE_TYPES.get(ref_name, object))
    assert exp.reference.name == ref_name
    assert len(exp.segments) >= 1
    values = np.concatenate(exp.segments)
    assert np.all(np.isfinite(values))
    assert exp.actuator.x_min <= values.min()
    assert values.max() <= exp.actuator.x_max

    assert exp.actuator.name == cfg["actuator"]["name"]
    assert exp.loop.init_low == exp.actuator.u_min
    assert exp.loop.init_high == exp.actuator.u_max


# ---------------------------------------------------------------- every option builds
@pytest.mark.parametrize("group", GROUPS)
def test_group_has_its_default_option(group: str) -> None:
    assert DEFAULTS[group] in options(group)


@pytest.mark.parametrize(
    ("group", "option"),
    [pytest.param(g, o, id=f"{g}={o}") for g in GROUPS for o in options(g)],
)
def test_every_option_composes_resolves_and_builds(group: str, option: str) -> None:
    cfg = compose_cfg([f"{group}={option}"])
    assert cfg[group].get("name", option) == option  # convention: an option's name is its file's
    container = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(container, dict)
    check_experiment(build_experiment(container), container)


COMBINATIONS = list(
    itertools.product(
        options("actuator"), options("controller"), options("reference"), options("plant")
    )
)


@pytest.mark.parametrize(
    ("actuator", "controller", "reference", "plant"),
    COMBINATIONS,
    ids=["-".join(c) for c in COMBINATIONS],
)
def test_every_combination_builds(actuator: str, controller: str, reference: str, plant: str):
    cfg = resolved(
        [
            f"actuator={actuator}",
            f"controller={controller}",
            f"reference={reference}",
            f"plant={plant}",
        ]
    )
    assert cfg["actuator"]["name"] == actuator
    exp = build_experiment(cfg)
    check_experiment(exp, cfg)
    if cfg["controller"]["name"].startswith("pmoloc"):
        # the controller defaults interpolate the actuator's tuning (Table I per actuator)
        tuning = cfg["actuator"]["tuning"]
        assert exp.controller.config.sigma_c == tuning["sigma_c"]
        assert exp.controller.config.error_gain == tuning["error_gain"]
        assert exp.controller.config.num_candidates == tuning["num_candidates"]
    if isinstance(exp.reference, (RandomSteps, Varying)):
        # the reference's default range is the actuator's angle range
        assert (exp.reference.low, exp.reference.high) == (exp.actuator.x_min, exp.actuator.x_max)


@pytest.mark.parametrize("actuator", options("actuator"))
def test_actuator_physics_match_the_simulators_nominal_actuators(actuator: str) -> None:
    exp = build([f"actuator={actuator}"])
    if actuator not in ACTUATORS:
        pytest.skip(f"no nominal ActuatorPhysics for {actuator!r} in pmoloc.plants.sim")
    assert exp.actuator.physics == ACTUATORS[actuator]
    assert exp.actuator.u_max <= exp.actuator.physics.p_max


# ---------------------------------------------------------------- golden values
def test_default_composition_is_table_one() -> None:
    choices = compose_cfg(hydra_config=True).hydra.runtime.choices
    assert {g: choices[g] for g in GROUPS} == DEFAULTS
    c = resolved()
    assert c["smoke"] is False
    assert c["actuator"]["name"] == "A"
    assert (c["actuator"]["u_min"], c["actuator"]["u_max"]) == (0.0, 120.0)
    assert (c["actuator"]["x_min"], c["actuator"]["x_max"]) == (0.0, 130.0)
    assert c["controller"]["name"] == "pmoloc"
    assert c["controller"]["sigma_c"] == 0.1
    assert c["controller"]["error_gain"] == 0.1
    assert c["controller"]["num_candidates"] == 120
    assert c["controller"]["candidates"] == "grid"
    assert c["controller"]["cost"] == "saturating"
    assert c["loop"]["num_init_samples"] == 120
    assert c["loop"]["tolerance"] == 0.01
    assert c["loop"]["stop_on_converge"] is False
    assert c["reference"]["name"] == "random_steps"
    assert c["reference"]["num_steps"] == 10
    assert c["reference"]["step_duration_s"] == 3.0
    assert (c["reference"]["low"], c["reference"]["high"]) == (0.0, 130.0)
    assert c["plant"]["name"] == "sim"
    assert c["plant"]["dt"] == 0.1

    exp = build_experiment(c)
    ctrl = exp.controller.config
    assert (ctrl.u_min, ctrl.u_max, ctrl.x_min, ctrl.x_max) == (0.0, 120.0, 0.0, 130.0)
    assert (ctrl.sigma_c, ctrl.error_gain, ctrl.num_candidates) == (0.1, 0.1, 120)
    assert (exp.loop.num_init_samples, exp.loop.tolerance) == (120, 0.01)
    assert isinstance(exp.reference, RandomSteps)
    assert len(exp.segments) == 10
    assert all(len(s) == 30 for s in exp.segments)  # 3 s at 10 Hz
    assert all(np.all(s == s[0]) for s in exp.segments)  # steps
    assert isinstance(exp.plant, SoftActuatorSim)
    assert exp.plant.dt == 0.1


def test_pmoloc_quadratic_changes_only_the_cost() -> None:
    base = resolved()
    quad = resolved(["controller=pmoloc_quadratic"])
    assert quad["controller"]["cost"] == "quadratic"
    assert quad["controller"]["name"] == "pmoloc_quadratic"
    for key in ("sigma_c", "error_gain", "num_candidates", "candidates", "model"):
        assert quad["controller"][key] == base["controller"][key]
    exp = build_experiment(quad)
    assert exp.controller.config.cost == "quadratic"
    assert (exp.controller.config.sigma_c, exp.controller.config.num_candidates) == (0.1, 120)


def test_actuator_b() -> None:
    c = resolved(["actuator=B"])
    assert c["controller"]["num_candidates"] == 150
    assert c["loop"]["num_init_samples"] == 150
    assert (c["actuator"]["u_min"], c["actuator"]["u_max"]) == (0.0, 150.0)
    assert (c["actuator"]["x_min"], c["actuator"]["x_max"]) == (0.0, 160.0)
    assert (c["reference"]["low"], c["reference"]["high"]) == (0.0, 160.0)
    exp = build_experiment(c)
    assert exp.controller.config.num_candidates == 150
    assert (exp.actuator.x_min, exp.actuator.x_max) == (0.0, 160.0)


# Public keys of docs/command-line.md with a valid new value each.
PUBLIC_KEYS: dict[str, Any] = {
    "actuator.name": "A",
    "actuator.u_min": 5.0,
    "actuator.u_max": 110.0,
    "actuator.x_min": 2.0,
    "actuator.x_max": 125.0,
    "actuator.physics.p_max": 125.0,
    "actuator.physics.p0": 6.0,
    "actuator.physics.theta_max": 128.0,
    "actuator.physics.curve": -0.5,
    "actuator.physics.hysteresis_thresholds": [3.0, 8.0, 15.0],
    "actuator.physics.hysteresis_weights": [0.05, 0.05, 0.05],
    "actuator.physics.tau_valve": 0.05,
    "actuator.physics.tau_mech": 0.05,
    "actuator.physics.creep_fraction": 0.05,
    "actuator.physics.tau_creep": 1.2,
    "actuator.physics.angle_noise": 0.1,
    "actuator.physics.pressure_noise": 0.2,
    "controller.sigma_c": 0.2,
    "controller.error_gain": 0.05,
    "controller.num_candidates": 60,
    "controller.candidates": "random",
    "controller.cost": "quadratic",
    "loop.num_init_samples": 50,
    "loop.tolerance": 0.02,
    "loop.stop_on_converge": True,
    "loop.learn": False,
    "reference.num_steps": 5,
    "reference.step_duration_s": 2.0,
    "reference.low": 10.0,
    "reference.high": 100.0,
    "reference.seed": 3,
    "plant.unit": 1,
    "plant.block_angle": 30.0,
    "plant.block_stiffness": 2.0,
    "plant.seed": 4,
    "mlflow.tracking_uri": "sqlite:///elsewhere.db",
    "mlflow.experiment": "fig3a",
}


def _override(key: str, value: Any) -> str:
    if isinstance(value, bool):
        return f"{key}={str(value).lower()}"
    if isinstance(value, list):
        return f"{key}=[{','.join(map(str, value))}]"
    return f"{key}={value}"


@pytest.mark.parametrize("key", list(PUBLIC_KEYS))
def test_public_key_exists_and_can_be_overridden(key: str) -> None:
    missing = object()
    assert OmegaConf.select(compose_cfg(), key, default=missing) is not missing, key
    value = PUBLIC_KEYS[key]
    cfg = resolved([_override(key, value)])
    assert OmegaConf.select(OmegaConf.create(cfg), key) == value
    build_experiment(cfg)


def test_public_keys_reach_the_built_objects() -> None:
    exp = build([_override(k, v) for k, v in PUBLIC_KEYS.items()])
    ph = exp.actuator.physics
    assert (exp.actuator.u_min, exp.actuator.u_max) == (5.0, 110.0)
    assert (exp.actuator.x_min, exp.actuator.x_max) == (2.0, 125.0)
    assert (ph.p_max, ph.tau_valve, ph.hysteresis_thresholds) == (125.0, 0.05, (3.0, 8.0, 15.0))
    c = exp.controller.config
    assert (c.sigma_c, c.error_gain, c.num_candidates) == (0.2, 0.05, 60)
    assert (c.candidates, c.cost) == ("random", "quadratic")
    assert (exp.loop.num_init_samples, exp.loop.tolerance) == (50, 0.02)
    assert exp.loop.stop_on_converge is True and exp.loop.learn is False
    r = exp.reference
    assert (r.num_steps, r.step_duration_s, r.low, r.high, r.seed) == (5, 2.0, 10.0, 100.0, 3)
    assert len(exp.segments) == 5 and all(len(s) == 20 for s in exp.segments)
    assert (exp.plant.block_angle, exp.plant.block_stiffness, exp.plant.seed) == (30.0, 2.0, 4)
    assert exp.plant.name == "sim:A/unit1"
    assert exp.plant.physics != ph  # a fabrication unit's draw, not the nominal physics


def test_given_step_commands() -> None:
    exp = build(["reference=steps", "reference.values=[66.3,114.6,25.9]"])
    assert isinstance(exp.reference, Steps)
    assert exp.reference.values.tolist() == [66.3, 114.6, 25.9]
    assert [s[0] for s in exp.segments] == [66.3, 114.6, 25.9]
    assert all(np.all(s == s[0]) and len(s) == 30 for s in exp.segments)


# ---------------------------------------------------------------- bad values
BAD_VALUES: list[tuple[list[str], str]] = [
    (["controller.num_candidates=0"], "controller.num_candidates"),
    (["controller.num_candidates=-5"], "controller.num_candidates"),
    (["controller.num_candidates=2.5"], "controller.num_candidates"),
    (["controller.sigma_c=0"], "controller.sigma_c"),
    (["controller.sigma_c=-0.1"], "controller.sigma_c"),
    (["controller.error_gain=-1"], "controller.error_gain"),
    (["controller.candidates=foo"], "controller.candidates"),
    (["controller.cost=foo"], "controller.cost"),
    (["+controller.bogus=1"], "controller.bogus"),
    (["+controller.model.bogus=1"], "controller.model.bogus"),
    (["actuator.u_min=130"], "actuator.u_min"),
    (["actuator.x_min=140"], "actuator.x_min"),
    (["actuator.u_max=200"], "actuator.u_max"),
    (["+actuator.bogus=1"], "actuator.bogus"),
    (["actuator.physics.tau_valve=0"], "actuator.physics.tau_valve"),
    (["+actuator.physics.bogus=1"], "actuator.physics.bogus"),
    (["reference.high=200"], "reference.high"),
    (["reference.low=-10"], "reference.low"),
    (["actuator=B", "reference.high=170"], "reference.high"),
    (["reference.num_steps=0"], "reference.num_steps"),
    (["reference.step_duration_s=0"], "reference.step_duration_s"),
    (["reference.seed=-1"], "reference.seed"),
    (["reference=steps", "reference.values=[10,500]"], "reference.values"),
    (["reference=steps", "reference.values=[]"], "reference.values"),
    (["loop.tolerance=0"], "loop.tolerance"),
    (["loop.tolerance=1"], "loop.tolerance"),
    (["loop.num_init_samples=1"], "loop.num_init_samples"),
    (["+loop.bogus=1"], "loop.bogus"),
    (["plant.unit=-1"], "plant.unit"),
    (["plant.block_stiffness=-1"], "plant.block_stiffness"),
    (["+reference.bogus=1"], "reference.bogus"),
    (["loop.stop_on_converge=maybe"], "loop.stop_on_converge"),
    (["controller.num_candidates=true"], "controller.num_candidates"),
    (["controller.sigma_c=abc"], "controller.sigma_c"),
    (["controller.num_candidates=1e7"], "controller.num_candidates"),
    (["controller.num_candidates=100001"], "controller.num_candidates"),
    (["controller=pmoloc_quadratic", "controller.num_candidates=1e6"], "controller.num_candidates"),
    (["plant.block_angle=-50"], "plant.block_angle"),
    (["plant.block_angle=131"], "plant.block_angle"),
    (["actuator=C", "plant.block_angle=161"], "plant.block_angle"),
    (["controller.sigma_c=inf"], "controller.sigma_c"),
    (["controller.error_gain=nan"], "controller.error_gain"),
    (["reference=steps", "reference.values=[50,-inf]"], "reference.values"),
    (["reference.num_steps=2.5"], "reference.num_steps"),
    (["reference.num_steps=abc"], "reference.num_steps"),
]


# More bad values: unknown keys, wrong types, sections checked by the builders.
BAD_VALUES_NOT_CAUGHT = [
    pytest.param(
        ["+plant.bogus=1"],
        "plant.bogus",
        id="plant.bogus",
    ),
    pytest.param(
        ["controller.model.trainer=foo"],
        "controller.model.trainer",
        id="controller.model.trainer",
    ),
    pytest.param(
        ["plant.unit=abc"],
        "plant.unit",
        id="plant.unit=abc",
    ),
    pytest.param(
        ["plant.unit=1.5"],
        "plant.unit",
        id="plant.unit=1.5",
    ),
    pytest.param(
        ["plant.seed=-1"],
        "plant.seed",
        id="plant.seed=-1",
    ),
    pytest.param(
        ["reference=steps", "reference.values=abc"],
        "reference.values",
        id="reference.values=abc",
    ),
    pytest.param(
        ["+mlflow.bogus=1"],
        "mlflow.bogus",
        id="mlflow.bogus",
    ),
    pytest.param(
        ["mlflow.experiment=null"],
        "mlflow.experiment",
        id="mlflow.experiment=null",
    ),
]


@pytest.mark.parametrize(
    ("overrides", "key"),
    [pytest.param(o, k, id=" ".join(o)) for o, k in BAD_VALUES] + BAD_VALUES_NOT_CAUGHT,
)
def test_bad_value_is_a_config_error_naming_the_key(overrides: list[str], key: str) -> None:
    cfg = resolved(overrides)  # composes and resolves: the value is checked by the build
    with pytest.raises(ConfigError) as excinfo:
        build_experiment(cfg)
    assert excinfo.value.key == key
    assert key in str(excinfo.value)


@pytest.mark.parametrize(
    ("overrides", "error"),
    [
        (["actuator=Z"], MissingConfigException),
        (["controller=nope"], MissingConfigException),
        (["reference=nope"], MissingConfigException),
        (["plant=nope"], MissingConfigException),
        (["mlflow=nope"], MissingConfigException),
        (["sweep=nope"], MissingConfigException),  # not "optional": an unknown sweep is an error
        (["controller.sigmac=0.2"], ConfigCompositionException),  # a typo'd key
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) else v.__name__,
)
def test_unknown_option_or_key_fails_at_compose_time(overrides: list[str], error: type) -> None:
    with pytest.raises(error) as excinfo:
        compose_cfg(overrides)
    name = overrides[0].split("=")[0]
    assert name in str(excinfo.value)


# ---------------------------------------------------------------- non-finite numbers, bounds
def numeric_leaves(cfg: Any, key: str = "") -> list[str]:
    """The config paths of every number (not bool) in a resolved config, lists as one key."""
    if isinstance(cfg, dict):
        return [p for k, v in cfg.items() for p in numeric_leaves(v, f"{key}.{k}" if key else k)]
    if isinstance(cfg, list):
        return (
            [key]
            if any(isinstance(v, int | float) and not isinstance(v, bool) for v in cfg)
            else []
        )
    return [key] if isinstance(cfg, int | float) and not isinstance(cfg, bool) else []


def set_key(cfg: dict[str, Any], key: str, value: Any) -> None:
    *parents, leaf = key.split(".")
    for part in parents:
        cfg = cfg[part]
    cfg[leaf] = [value] * len(cfg[leaf]) if isinstance(cfg[leaf], list) else value


NON_FINITE_CASES = [
    pytest.param(o, id=" ".join(o) or "default")
    for o in (
        [],
        ["controller=pilco"],
        ["controller=ilmpc"],
        ["reference=varying"],
        ["reference=steps", "plant.block_angle=30", "plant.unit=1"],
    )
]


@pytest.mark.parametrize("overrides", NON_FINITE_CASES)
@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan], ids=["inf", "-inf", "nan"])
def test_every_number_of_the_config_must_be_finite(overrides: list[str], value: float) -> None:
    """inf or nan in any numeric value of any section is a ConfigError naming that key."""
    cfg = resolved(overrides)
    keys = numeric_leaves(cfg)
    assert {"controller.seed", "plant.dt", "loop.tolerance", "actuator.physics.p0"} <= set(keys)
    for key in keys:
        bad = copy.deepcopy(cfg)
        set_key(bad, key, value)
        with pytest.raises(ConfigError) as excinfo:
            build_experiment(bad)
        assert excinfo.value.key == key, key


def test_num_candidates_up_to_the_bound_builds() -> None:
    assert MAX_CANDIDATES == 100_000
    exp = build([f"controller.num_candidates={MAX_CANDIDATES}", "controller.candidates=random"])
    assert exp.controller.config.num_candidates == MAX_CANDIDATES


def test_block_angle_within_the_actuators_range_builds() -> None:
    for angle in (0, 30, 130):
        assert build([f"plant.block_angle={angle}"]).plant is not None


# ---------------------------------------------------------------- smoke=true
@pytest.mark.parametrize("value", ["no", "yes", "1", "0", "null", "abc"])
def test_smoke_must_be_a_boolean(value: str) -> None:
    cfg = resolved([f"smoke={value}"])
    with pytest.raises(ConfigError) as excinfo:
        check_smoke(cfg)
    assert excinfo.value.key == "smoke"
    with pytest.raises(ConfigError):
        apply_smoke(cfg)
    assert check_smoke(resolved(["smoke=true"])) is True
    assert check_smoke(resolved(["smoke=false"])) is False


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("reference.num_steps=abc", "expected an integer"),
        ("reference.num_steps=2.5", "integer"),
        ("reference.step_duration_s=abc", "expected a number"),
        ("loop.num_init_samples=many", "expected an integer"),
    ],
)
def test_smoke_leaves_a_bad_value_to_the_build(override: str, message: str) -> None:
    """Smoke's arithmetic takes validated values only: a bad one is refused naming its key."""
    cfg = resolved([override, "smoke=true"])
    apply_smoke(cfg)  # no TypeError/ValueError, the value is left as it is
    key = override.split("=")[0]
    with pytest.raises(ConfigError, match=message) as excinfo:
        build_experiment(cfg)
    assert excinfo.value.key == key


def test_smoke_shrinks_integral_floats_too() -> None:
    cfg = apply_smoke(resolved(["reference.num_steps=10.0", "smoke=true"]))
    assert cfg["reference"]["num_steps"] == SMOKE_NUM_STEPS


SMOKE_CASES = [
    pytest.param(
        a,
        r,
        id=f"{a}-{r}",
    )
    for a in options("actuator")
    for r in options("reference")
]


@pytest.mark.parametrize(("actuator", "reference"), SMOKE_CASES)
def test_smoke_shrinks_the_run(actuator: str, reference: str) -> None:
    cfg = resolved([f"actuator={actuator}", f"reference={reference}", "smoke=true"])
    assert cfg["smoke"] is True
    full = build_experiment(cfg)  # smoke=true alone changes nothing before apply_smoke
    assert apply_smoke(cfg) is cfg
    exp = build_experiment(cfg)
    check_experiment(exp, cfg)
    assert exp.loop.num_init_samples <= SMOKE_INIT_SAMPLES == 40
    assert exp.loop.num_init_samples <= full.loop.num_init_samples
    assert sum(map(len, exp.segments)) <= sum(map(len, full.segments))
    if "num_steps" in cfg["reference"]:
        assert cfg["reference"]["num_steps"] <= SMOKE_NUM_STEPS
    assert len(exp.segments) <= SMOKE_NUM_STEPS == 3


def test_smoke_defaults() -> None:
    cfg = resolved(["smoke=true"])
    apply_smoke(cfg)
    assert cfg["reference"]["num_steps"] == 3
    assert cfg["reference"]["step_duration_s"] <= 2.0
    assert cfg["loop"]["num_init_samples"] == 40
    assert cfg["controller"]["model"]["first_iters"] <= 20
    exp = build_experiment(cfg)
    assert len(exp.segments) == 3
    assert exp.loop.num_init_samples == 40


def test_smoke_keeps_given_steps_in_order() -> None:
    cfg = resolved(["reference=steps", "reference.values=[66.3,114.6,25.9,80,10]", "smoke=true"])
    apply_smoke(cfg)
    exp = build_experiment(cfg)
    assert exp.reference.values.tolist() == [66.3, 114.6, 25.9]


def test_hardware_without_a_port_names_plant_port() -> None:
    cfg = OmegaConf.to_container(compose_cfg(["plant=hardware", "plant.port=null"]), resolve=True)
    with pytest.raises(ConfigError) as excinfo:
        build_experiment(cfg)
    assert excinfo.value.key == "plant.port"


def test_hardware_learns_in_the_background_and_sim_does_not() -> None:
    assert build(["plant=hardware"]).loop.background_learning is True
    assert build([]).loop.background_learning is False


# ---------------------------------------------------------------- _target_: instantiation
class Gain:
    """A user-style controller: options as keyword arguments, told the actuator and dt."""

    def __init__(self, gain: float, *, actuator: Any, dt: float, name: str = "gain") -> None:
        if gain <= 0:
            raise ConfigError("controller.gain", f"must be > 0, got {gain}")
        self.gain, self.actuator, self.dt, self.name = gain, actuator, dt, name

    def learn(self, X: np.ndarray, U: np.ndarray, Y: np.ndarray) -> None:
        pass

    def begin_iteration(self, reference: np.ndarray) -> None:
        pass

    def act(self, x: np.ndarray, r: float) -> Any:
        raise NotImplementedError


class Unnamed(Gain):
    """A controller without a ``name`` parameter or attribute: it gets the section's."""

    def __init__(self, gain: float = 1.0) -> None:
        self.gain = gain


def build_gain(section: dict[str, Any], actuator: Any, dt: float) -> Gain:
    """A builder (``section``, ``actuator``) that also takes the control period."""
    s = {k: v for k, v in section.items() if k != "name"}
    return Gain(**s, actuator=actuator, dt=dt, name=section["name"])


class NotAController:
    name = "nope"


class FixedPeriodPlant:
    """A plant that runs at 0.2 s whatever ``plant.dt`` says."""

    name, dt = "fixed", 0.2

    def reset(self) -> np.ndarray:
        return np.zeros(2)

    def step(self, u: float) -> np.ndarray:
        return np.zeros(2)

    def close(self) -> None:
        pass


HERE = __name__  # how this module is imported under pytest (tests/ is on sys.path)


def with_controller(section: dict[str, Any], overrides: Sequence[str] = ()) -> dict[str, Any]:
    cfg = resolved(overrides)
    cfg["controller"] = section
    return cfg


@pytest.mark.parametrize("group", ["controller", "plant", "reference"])
def test_every_component_option_names_its_target_and_its_name(group: str) -> None:
    for option in options(group):
        section = resolved([f"{group}={option}"])[group]
        assert section["name"] == option
        target = import_target(section["_target_"], f"{group}._target_")
        assert callable(target), option  # the project's own or a user's module: it imports


def user_options() -> list[Any]:
    """``(config folder, group, option)`` of every ``<folder>/<group>/<option>.yaml`` of
    :data:`USER_CONF_DIRS`; one skipped case if there is none."""
    found = [
        pytest.param(d, p.parent.name, p.stem, id=f"{p.parent.name}={p.stem}")
        for d in USER_CONF_DIRS
        for p in sorted(d.glob("*/*.yaml"))
    ]
    why = "no user config folder (PMOLOC_CONFIG_DIRS)" if not USER_CONF_DIRS else "it is empty"
    return found or [pytest.param(None, None, None, marks=pytest.mark.skip(reason=why))]


@pytest.mark.parametrize(("conf_dir", "group", "option"), user_options())
def test_a_user_config_composes_and_builds(conf_dir: Path, group: str, option: str) -> None:
    """As ``python run.py --config-dir <folder> <group>=<option>`` composes it."""
    cfg = resolved([f"hydra.searchpath=[file://{conf_dir}]", f"{group}={option}"])
    if group in ("controller", "plant", "reference"):
        assert cfg[group]["name"] == option
    check_experiment(build_experiment(cfg), cfg)


def test_both_spellings_of_an_import_path() -> None:
    assert import_target("pmoloc.references.Steps", "k") is Steps
    assert import_target("pmoloc.references:Steps", "k") is Steps
    assert import_target(f"{HERE}:Gain", "k") is Gain


def test_a_keyword_target_gets_its_options_the_actuator_and_the_control_period() -> None:
    cfg = with_controller(
        {"_target_": f"{HERE}.Gain", "name": "mine", "gain": 2}, ["plant.dt=0.05"]
    )
    exp = build_experiment(cfg)
    ctrl = exp.controller
    assert isinstance(ctrl, Gain) and isinstance(ctrl, Controller)
    assert (ctrl.gain, ctrl.name, ctrl.dt, exp.dt) == (2.0, "mine", 0.05, 0.05)
    assert isinstance(ctrl.gain, float)
    assert ctrl.actuator is exp.actuator and ctrl.actuator.u_max == 120.0
    assert exp.plant.dt == 0.05


def test_a_builder_target_gets_the_control_period_when_it_takes_it() -> None:
    section = {"_target_": f"{HERE}.build_gain", "name": "mine", "gain": 0.5}
    exp = build_experiment(with_controller(section))
    assert (exp.controller.gain, exp.controller.dt, exp.controller.name) == (0.5, 0.1, "mine")


def test_a_target_without_a_name_gets_the_sections() -> None:
    exp = build_experiment(with_controller({"_target_": f"{HERE}.Unnamed", "name": "anon"}))
    assert exp.controller.name == "anon"


def test_dt_repeated_in_the_controller_section_must_be_the_plants() -> None:
    section = {"_target_": f"{HERE}.Gain", "name": "mine", "gain": 1.0, "dt": 0.1}
    assert build_experiment(with_controller(section)).controller.dt == 0.1  # dt: ${plant.dt}
    with pytest.raises(ConfigError) as excinfo:
        build_experiment(with_controller({**section, "dt": 0.2}))
    assert excinfo.value.key == "controller.dt"


BAD_TARGETS = [
    ({"gain": "abc"}, "controller.gain", "expected a number"),
    ({"gain": -1}, "controller.gain", "must be > 0"),
    ({"gain": 1, "bogus": 1}, "controller.bogus", "unknown key"),
    ({}, "controller.gain", "missing value"),
    ({"gain": 1, "actuator": {}}, "controller.actuator", "reserved"),
    ({"_target_": None}, "controller._target_", "missing value"),
    ({"_target_": 3}, "controller._target_", "import path"),
    ({"_target_": "no_such_module_xyz.Ctrl"}, "controller._target_", "cannot import"),
    ({"_target_": "pmoloc.references.Nope"}, "controller._target_", "no attribute 'Nope'"),
    ({"_target_": "pmoloc.types.ANGLE"}, "controller._target_", "not a class or a function"),
    ({"_target_": f"{HERE}.NotAController"}, "controller._target_", "not a Controller"),
]


@pytest.mark.parametrize(
    ("section", "key", "message"), BAD_TARGETS, ids=[f"{k}:{m}" for _, k, m in BAD_TARGETS]
)
def test_a_bad_target_or_option_is_a_config_error_naming_the_key(
    section: dict[str, Any], key: str, message: str
) -> None:
    cfg = with_controller({"_target_": f"{HERE}.Gain", "name": "mine", **section})
    with pytest.raises(ConfigError) as excinfo:
        build_experiment(cfg)
    assert excinfo.value.key == key
    assert message in str(excinfo.value)


def test_a_target_whose_module_needs_a_missing_module_says_which(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "needs_missing.py").write_text("import no_such_dependency_xyz\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ConfigError) as excinfo:
        build_experiment(with_controller({"_target_": "needs_missing.Ctrl", "name": "x"}))
    assert excinfo.value.key == "controller._target_"
    assert "no_such_dependency_xyz" in str(excinfo.value)


def test_a_plant_that_runs_at_another_period_than_plant_dt_is_refused() -> None:
    cfg = resolved()
    cfg["plant"] = {"_target_": f"{HERE}.FixedPeriodPlant", "name": "fixed"}
    with pytest.raises(ConfigError) as excinfo:
        build_experiment(cfg)
    assert excinfo.value.key == "plant.dt"
    cfg["plant"]["dt"] = 0.2  # a keyword target without a dt parameter: an unknown key
    with pytest.raises(ConfigError) as excinfo:
        build_experiment(cfg)
    assert excinfo.value.key == "plant.dt"
