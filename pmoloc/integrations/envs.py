"""The simulated soft actuator as a Gymnasium environment, ``pmoloc/SoftActuator-v0``.

``import pmoloc.integrations.envs`` registers it; ``gymnasium.make("pmoloc/SoftActuator-v0",
actuator="B")`` then builds it: the actuator file, the plant and the reference that
``run.py actuator=B`` builds, by the same factory (:mod:`pmoloc.config.build`; the configs of a
checkout or of an installed wheel, :mod:`pmoloc.config.files`), and one whole reference of
:mod:`pmoloc.references` an episode, so any RL or MPC library can drive the same plant as
``run.py``. Importing this module does not import torch or MLflow, and changes no thread count
of the process: an agent's library (Stable-Baselines3 on torch) that should run on one core
calls :func:`use_threads` itself, before it trains. docs/gymnasium.md has the rest.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import numbers
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from pmoloc.config.build import (
    MIN_DT,
    TARGET,
    Actuator,
    build_reference,
    check_finite,
)
from pmoloc.config.builders.sim import build_sim
from pmoloc.config.files import conf_dir
from pmoloc.controllers.costs import expected_saturating_cost
from pmoloc.errors import ConfigError
from pmoloc.metrics import iteration_error, relative_error
from pmoloc.numerics import use_threads  # noqa: F401  (an RL agent on this env calls it)
from pmoloc.plants.sim import ActuatorPhysics
from pmoloc.references import RandomSteps, Reference, Steps, Varying

ENV_ID = "pmoloc/SoftActuator-v0"
REFERENCES: dict[str, type] = {"random_steps": RandomSteps, "steps": Steps, "varying": Varying}
_REFERENCE_DEFAULTS = {"random_steps": {"num_steps": 10}}  # conf/reference/random_steps.yaml
_SEED_MAX = 2**31 - 1


def _kwarg(key: str, exc: ConfigError) -> ConfigError:
    """Re-key a library ``ConfigError`` (``plant.unit``) by the env's kwarg (``unit``)."""
    return ConfigError(key, exc.message)


def _real(
    key: str, value: Any, expected: str, ok: Callable[[float], bool] = math.isfinite
) -> float:
    """``value`` as a float if it is a finite real number with ``ok(value)``, else raise."""
    real = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if not (real and math.isfinite(value) and ok(value)):
        raise ConfigError(key, f"expected {expected}, got {value!r}")
    return float(value)


def _plain(value: Any) -> Any:
    """A NumPy scalar (``np.int64(1)``) as the Python number the factory's type checks take."""
    return value.item() if isinstance(value, np.generic) else value


def load_actuator(actuator: str | ActuatorPhysics) -> Actuator:
    """The actuator section ``run.py actuator=<name>`` uses, checked by the factory
    (:meth:`pmoloc.config.build.Actuator.from_config`): bounds, physics and name.

    Args:
        actuator: a name (``"A"``, ``"B"``, ``"C"``, any ``<name>.yaml`` of the config
            directory's ``actuator/``: :func:`pmoloc.config.files.conf_dir`), the path of
            such a yaml file, or an :class:`ActuatorPhysics` (named ``custom``, bounds ``u``
            in ``[0, p_max]`` and ``x`` in ``[0, theta_max]``).

    Raises:
        ConfigError: (a ``ValueError``) naming ``actuator``: an unknown name, a missing or
            bad file (the message names the file), a file without a ``physics`` section.
    """
    if isinstance(actuator, ActuatorPhysics):
        return Actuator("custom", 0.0, actuator.p_max, 0.0, actuator.theta_max, actuator)
    if not isinstance(actuator, str):
        raise ConfigError("actuator", f"expected a name or ActuatorPhysics, got {actuator!r}")
    folder = conf_dir() / "actuator"
    explicit = actuator.endswith((".yaml", ".yml"))
    path = Path(actuator) if explicit else folder / f"{actuator}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in folder.glob("*.yaml"))
        if explicit or known:
            raise ConfigError(
                "actuator",
                f"expected one of {known} or a yaml file, got {actuator!r} (no file {path})",
            )
        raise ConfigError("actuator", f"no actuator file {path}: the configs are not installed")
    import yaml  # here: importing OmegaConf would slow every import of this module
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:  # read as Hydra reads conf/
        section = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
    except (OSError, yaml.YAMLError, OmegaConfBaseException) as exc:
        raise ConfigError(
            "actuator", f"{path}: cannot read it: {' '.join(str(exc).split())}"
        ) from None
    if not isinstance(section, dict):
        raise ConfigError("actuator", f"{path}: expected the keys of an actuator, got {section!r}")
    try:
        check_finite(section, "actuator")
        act = Actuator.from_config(section)
    except ConfigError as exc:
        raise ConfigError("actuator", f"{path}: {exc.key}: {exc.message}") from None
    if act.physics is None:
        raise ConfigError("actuator", f"{path}: no physics section (the simulator's)")
    return act


class SoftActuatorEnv(gym.Env[np.ndarray, np.ndarray]):
    """Track a reference angle with a soft pneumatic actuator (the simulator of docs/plants.md).

    ## Action Space

    ``ndarray`` of shape ``(1,)``, float32: the valve's pressure command in kPa. It is clipped
    to ``[u_min, u_max]`` and rounded to 1 kPa (``info["u_applied"]``) as on the rig. RL agents
    usually want ``gymnasium.wrappers.RescaleAction(env, -1, 1)`` around it.

    | Num | Action           | Min     | Max     |
    |-----|------------------|---------|---------|
    | 0   | pressure command | `u_min` | `u_max` |

    ## Observation Space

    ``ndarray`` of shape ``(3,)``, float32 (Gymnasium's convention; ``info`` has the float64
    values). Measurements are noisy: the angle may leave ``[x_min, x_max]`` by up to the safety
    margin ``m`` (``safety_margin_deg``) and the pressure dip below 0; observations are clipped
    to the Box. The reference is the one the *next* action should reach (the last one at the
    episode's end).

    | Num | Observation             | Min         | Max         |
    |-----|-------------------------|-------------|-------------|
    | 0   | bending angle, deg      | `x_min - m` | `x_max + m` |
    | 1   | valve pressure, kPa     | 0           | `p_max`     |
    | 2   | reference angle, deg    | `x_min`     | `x_max`     |

    ## Rewards

    The negative saturating cost of PMOLOC (:mod:`pmoloc.controllers.costs`) in normalised units,
    ``e = (angle - reference) / (x_max - x_min)``: *r = -(1 - exp(-e² / (2 σc²)))*, in
    ``[-1, 0]``, with the angle measured after the action and the reference it was taken for.

    ## Starting State

    Vented (0 kPa) at rest with cleared hysteresis memory; the first observation is measured.

    ## Episode End

    ``terminated`` when the measured angle exceeds ``x_max + m`` (the hardware plant's safety
    rule); ``truncated`` after the reference's last sample (all segments at ``1 / dt`` Hz).

    ## Info

    Every step: ``t`` (s), ``iteration`` (segment index), ``reference``, ``angle``,
    ``pressure``, ``u_applied`` and ``error = reference - angle``. At the episode's end also
    ``tracking_errors`` (eq. 12 per completed iteration, deg) and ``relative_errors``, for
    :mod:`pmoloc.metrics`.

    ## Seeding

    ``reset(seed=s)`` seeds the env's ``np_random``, the sensor noise and the reference draw
    (``random_steps``, ``varying``) with ``s``: the same plant noise and reference as
    ``run.py seed=s``. ``reset()`` draws both seeds from ``np_random``; the very first
    ``reset()`` uses the constructor's ``seed`` if given.

    Args:
        actuator: ``"A"``, ``"B"``, ``"C"``, an actuator yaml or an :class:`ActuatorPhysics`
            (see :func:`load_actuator`).
        unit: fabrication unit (:meth:`ActuatorPhysics.unit`); ``None`` = the nominal design.
        block_angle: angle of a blocking obstacle, deg (Fig. 8); ``None`` = free bending.
        block_stiffness: contact stiffness relative to the actuator's.
        reference: ``"random_steps"``, ``"steps"``, ``"varying"`` or a :class:`Reference`.
        reference_kwargs: arguments of the reference class (``num_steps``, ``values``, ...);
            ``low``/``high`` default to ``[x_min, x_max]``, the seed comes from ``reset``.
        seed: seed of the first ``reset()`` without a seed.
        sigma_c: cost width σc (normalised angle), > 0.
        safety_margin_deg: margin ``m`` of the termination bound and the angle Box, deg.
        u_min, u_max, x_min, x_max: override the actuator's bounds (kPa, deg).
        dt: control period, s.
        render_mode: none is supported.

    Raises:
        ConfigError: a ``ValueError`` whose message names the bad kwarg.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        actuator: str | ActuatorPhysics = "A",
        *,
        unit: int | None = None,
        block_angle: float | None = None,
        block_stiffness: float = 1.0,
        reference: str | Reference = "random_steps",
        reference_kwargs: Mapping[str, Any] | None = None,
        seed: int | None = None,
        sigma_c: float = 0.1,
        safety_margin_deg: float = 10.0,
        u_min: float | None = None,
        u_max: float | None = None,
        x_min: float | None = None,
        x_max: float | None = None,
        dt: float = 0.1,
        render_mode: str | None = None,
    ) -> None:
        act = load_actuator(actuator)
        bounds = {k: getattr(act, k) for k in ("u_min", "u_max", "x_min", "x_max")}
        given = {"u_min": u_min, "u_max": u_max, "x_min": x_min, "x_max": x_max}
        bounds |= {k: _real(k, v, "a finite number") for k, v in given.items() if v is not None}
        if not 0.0 <= bounds["u_min"] < bounds["u_max"] <= act.physics.p_max:
            raise ConfigError("u_max", f"expected 0 <= u_min < u_max <= p_max, got {bounds}")
        if not bounds["x_min"] < bounds["x_max"]:
            raise ConfigError("x_max", f"expected x_min < x_max, got {bounds}")
        sigma_c = _real("sigma_c", sigma_c, "a finite number > 0", lambda v: v > 0)
        margin = _real("safety_margin_deg", safety_margin_deg, "a number >= 0", lambda v: v >= 0)
        if seed is not None and not (isinstance(seed, numbers.Integral) and seed >= 0):
            raise ConfigError("seed", f"expected None or an integer >= 0, got {seed!r}")
        if render_mode is not None:
            raise ConfigError("render_mode", f"no render modes are supported, got {render_mode!r}")
        dt = _real("dt", dt, f"a control period >= {MIN_DT:g} s", lambda v: v >= MIN_DT)
        self._actuator = dataclasses.replace(act, **bounds)
        # the plant=sim section of run.py, built and checked by the factory's own builder
        plant = {"unit": unit, "block_angle": block_angle, "block_stiffness": block_stiffness}
        plant = {k: _plain(v) for k, v in plant.items()} | {"seed": int(seed or 0), "dt": dt}
        try:
            check_finite(plant, "plant")
            self.plant = build_sim(plant, self._actuator)
        except ConfigError as exc:
            raise _kwarg(exc.key.removeprefix("plant."), exc) from None
        self.bounds: dict[str, float] = bounds  #: ``u_min, u_max, x_min, x_max`` (a controller's)
        self.sigma_c, self.safety_margin_deg = sigma_c, margin
        self.dt, self.render_mode, self._done = self.plant.dt, render_mode, True
        self._first_seed = None if seed is None else int(seed)
        self._reference, self._reference_kwargs = reference, dict(reference_kwargs or {})
        self._make_reference(int(seed or 0))  # fail now, not at reset
        self.limit = bounds["x_max"] + self.safety_margin_deg  #: termination bound, deg
        lo, hi = bounds["x_min"], bounds["x_max"]
        self.observation_space = spaces.Box(
            np.array([lo - self.safety_margin_deg, 0.0, lo], np.float32),
            np.array([self.limit, self.plant.physics.p_max, hi], np.float32),
            dtype=np.float32,
        )
        self.action_space = spaces.Box(
            np.float32(bounds["u_min"]), np.float32(bounds["u_max"]), (1,), np.float32
        )
        self.segments: list[np.ndarray] = []  #: the current episode's reference, per iteration

    def _make_reference(self, seed: int) -> Reference:
        ref, kw = self._reference, dict(self._reference_kwargs)
        if not isinstance(ref, str):
            if kw:
                raise ConfigError("reference_kwargs", "only for a reference given by name")
            if not callable(getattr(ref, "segments", None)):
                raise ConfigError("reference", f"expected a name or a Reference, got {ref!r}")
            key = "reference"
        else:
            if ref not in REFERENCES:
                raise ConfigError("reference", f"expected one of {sorted(REFERENCES)}, got {ref!r}")
            key = "reference_kwargs"
            if reserved := sorted({TARGET, "name", "seed"} & set(kw)):
                raise ConfigError(
                    f"{key}.{reserved[0]}",
                    "not allowed: set by the env (the seed by reset(seed=...))",
                )
            kw = {k: _plain(v) for k, v in kw.items()}
            cls = REFERENCES[ref]
            params = inspect.signature(cls).parameters
            x_range = {"low": self.bounds["x_min"], "high": self.bounds["x_max"], "seed": seed}
            x_range = {n: v for n, v in x_range.items() if n in params}
            section = {TARGET: f"{cls.__module__}.{cls.__qualname__}", "name": ref}
            section |= _REFERENCE_DEFAULTS.get(ref, {}) | x_range | kw
            try:  # as run.py builds its reference section: keys, types, missing values
                check_finite(kw, "reference")
                ref = build_reference(section, self._actuator, self.dt)
            except ConfigError as exc:
                raise _kwarg(exc.key.replace("reference", key, 1), exc) from None
        try:
            ref.validate(self.bounds["x_min"], self.bounds["x_max"])
            self.segments = [np.asarray(s, float) for s in ref.segments(self.dt)]
        except ConfigError as exc:
            raise _kwarg(exc.key.replace("reference", key, 1), exc) from None
        return ref

    def _obs(self, y: np.ndarray) -> np.ndarray:
        r = self._ref[min(self._k, len(self._ref) - 1)]
        obs = np.array([y[0], y[1], r], dtype=np.float32)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: vent the plant, reseed, draw the reference (see Seeding)."""
        if options:
            raise ConfigError("options", f"no reset options are supported, got {options!r}")
        seed, self._first_seed = seed if seed is not None else self._first_seed, None
        super().reset(seed=seed)
        if seed is None:
            plant_seed, ref_seed = (int(s) for s in self.np_random.integers(0, _SEED_MAX, 2))
        else:
            plant_seed = ref_seed = int(seed)
        self._make_reference(ref_seed)
        self._ref = np.concatenate(self.segments)
        self._iteration = np.repeat(np.arange(len(self.segments)), [len(s) for s in self.segments])
        self._angles = np.full(len(self._ref), np.nan)
        self._k, self._done = 0, False
        self.plant.seed = plant_seed  # re-applied by the plant's reset
        y = self.plant.reset()
        info = {"t": 0.0, "iteration": 0, "reference": float(self._ref[0])}
        return self._obs(y), info | {"angle": float(y[0]), "pressure": float(y[1])}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the pressure command for ``dt``; see the class docstring for the returns."""
        if self._done:
            raise RuntimeError("call reset() before step() and after an episode ended")
        raw = np.asarray(action)
        if raw.dtype.kind not in "iuf":  # "50", True, 1j, objects: not a pressure
            raise ValueError(f"action: expected one finite pressure (kPa), got {action!r}")
        a = raw.astype(float).ravel()
        if a.size != 1 or not np.isfinite(a[0]):
            raise ValueError(f"action: expected one finite pressure (kPa), got {action!r}")
        lo, hi = self.bounds["u_min"], self.bounds["u_max"]
        u = min(max(math.floor(min(max(a[0], lo), hi) + 0.5), lo), hi)  # clip, 1 kPa, as the rig
        y = self.plant.step(u)
        k, r = self._k, float(self._ref[self._k])
        self._angles[k], self._k = y[0], k + 1
        e = (y[0] - r) / (self.bounds["x_max"] - self.bounds["x_min"])
        reward = -float(expected_saturating_cost(e, 0.0, 0.0, self.sigma_c))  # var 0: the cost
        terminated = bool(y[0] > self.limit)
        truncated = not terminated and self._k == len(self._ref)
        self._done = terminated or truncated
        info: dict[str, Any] = {
            "t": round(self._k * self.dt, 9),
            "iteration": int(self._iteration[k]),
            "reference": r,
            "angle": float(y[0]),
            "pressure": float(y[1]),
            "u_applied": float(u),
            "error": r - float(y[0]),
        }
        if self._done:  # the metrics of every completed iteration
            done = self.segments[: int(self._iteration[k]) + truncated]
            angles = np.split(self._angles, np.cumsum([len(s) for s in done]))
            errs = [iteration_error(s, a) for s, a in zip(done, angles, strict=False)]  # + rest
            info["tracking_errors"] = np.array(errs)
            info["relative_errors"] = np.array(
                [relative_error(e, s) for e, s in zip(errs, done, strict=True)]
            )
        return self._obs(y), reward, terminated, truncated, info


if ENV_ID not in gym.registry:  # a reload must not re-register (Gymnasium would warn)
    gym.register(id=ENV_ID, entry_point="pmoloc.integrations.envs:SoftActuatorEnv")
