"""GP surrogate plant ``plant=gp_surrogate``: the paper's simulation protocol (docs/plants.md).

The paper simulated its actuator with a "true model": a GP trained on a dataset D1 of 1200
samples from the real system; the controller started from a second dataset D2 of 120 samples.
:class:`GPSurrogatePlant` is that true model. It is fitted once on D1's transitions (see
:mod:`pmoloc.plants.datasets` for the format and row convention) and then steps by sampling its
predictive distribution, so a user who records a rig (``scripts/record_dataset.py``) can
simulate it.

``step(u)`` returns the next state, shape ``(nx,)``:

========  =====  ==========================================================================
signal    unit   meaning
========  =====  ==========================================================================
``u``     kPa    command (rounded to the valve's resolution, clipped to ``[u_min, u_max]``)
``x[0]``  deg    bending angle, clipped to the box below
``x[1]``  kPa    valve pressure, clipped to the box below
========  =====  ==========================================================================

Equations. The model is :class:`pmoloc.models.gp.GPDynamicsModel` (SE-ARD, one GP per state
dimension on the normalised ``[x, u] -> Δx``), with the same normalisation as PMOLOC's model
(states by ``[x_min, x_max] x [u_min, u_max]``, control by ``[u_min, u_max]``):

1. ``μ, σ² = GP(x_t, u)``: predictive mean and variance of ``x_{t+1}`` (observation noise
   included, diagonal);
2. ``x_{t+1} = μ + σ ⊙ ε``, ``ε ~ N(0, I)`` from the seed's ``surrogate`` stream
   (:mod:`pmoloc.seeding`), re-seeded by ``reset()`` (``sample=False``: ``x_{t+1} = μ``,
   deterministic);
3. a clip of each state to the union of the actuator's range (``[x_min, x_max]`` for the
   angle, ``[u_min, u_max]`` for the pressure) and the range D1 covers, widened by
   ``clip_margin`` times the actuator's range (2 % by default): a sampled excursion into
   territory D1 never visited cannot run away, and an actuator that bends past ``x_max`` at
   full pressure (C) keeps its true reach.

Sampled noise is fed back: step 2 samples around the GP mean at the state the last step
returned, ``x_{t+1} ~ N(μ(x_t, u), Σ)``. Its variance is the GP's, larger than the sensor
noise that produced D1 (A: σ ≈ 0.6° at rest against the simulator's 0.25°, up to ≈ 5° in
fast transients, where the unobserved hysteresis and creep states show as noise); and at rest
the GP has learnt no pull back towards the rest angle, so a long rest is a slow random walk
held in by the clip. PMOLOC's tracking error on this plant (A, Table I: 3.5-3.9° on seeds 0
and 1) is therefore larger than on ``plant=sim`` (2.2-2.9°) and close to the paper's 3.59°;
``sample=False`` (the GP mean: 2.2-2.4°) is a deterministic plant with the simulator's
noise-free feel.

``reset()`` returns the rest state: D1's first row, the state measured right after the
recording plant's reset (0 kPa, at rest).

Hyperparameter cache. Fitting the true model on D1's 1199 transitions is the costly part
(5-10 s on two cores for A, B and C; far longer on a loaded machine), so the fitted
hyperparameters are stored beside the dataset (``D1.gp.json``: lengthscales, signal and
noise variances, and the SHA-256 of the training arrays, the ranges and the GP options they
were fitted with). A later construction with the same data and options loads them and only
factorises the posterior (0.2-0.3 s); a mismatch -- a changed CSV, other actuator ranges,
other options -- refits and rewrites the file (atomically, so parallel jobs cannot corrupt
it). Within one process the fitted model is also kept in memory, so building the same
surrogate again costs nothing.

Initial data. With ``init_data`` (D2) the plant carries :attr:`GPSurrogatePlant.initial_data`,
D2's transitions ``(X, U, Y)``. The closed loop uses them instead of random initial actions:
if ``plant.initial_data`` is not ``None``, it appends the first ``min(N, len(X))``
transitions (``N = loop.num_init_samples``) to its dataset and its timeseries (iteration −1),
then calls ``plant.reset()`` and starts the first iteration from the returned state.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import logging
import math
import time
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pmoloc import seeding
from pmoloc._moved import forward
from pmoloc.errors import ConfigError, ModelError
from pmoloc.models.gp import GPConfig, GPDynamicsModel, Hypers
from pmoloc.plants import parse_command
from pmoloc.plants.datasets import (
    ActuatorDataset,
    DatasetBounds,
    DatasetError,
    atomic_write,
)
from pmoloc.types import NX

log = logging.getLogger(__name__)

PROJECT_ROOT = Path(__file__).resolve().parents[2]
CACHE_FORMAT = "pmoloc.gp_surrogate/1"
MIN_D1_ROWS = 100  #: fewest D1 samples a true model is fitted on
MIN_D2_ROWS = 2  #: fewest D2 samples (one transition)
#: most D1 samples a true model is fitted on: the exact GP's fit costs N³ time and D x N²
#: memory (1200 rows: 5-10 s, ~0.2 GB; 4,000 rows ran over 5 min at 2.2 GB and 30,000 asked
#: for 21.6 GB), so twice the paper's D1 -- at most ~8x its fit time, ~4x its memory
MAX_D1_ROWS = 2400
_MEMORY: OrderedDict[str, GPDynamicsModel] = OrderedDict()  # fitted models of this process
_MEMORY_SIZE = 4


class GPSurrogatePlant:
    """A GP "true model" fitted on a recorded dataset; implements :class:`pmoloc.types.Plant`.

    Args:
        dataset: D1, the true model's training data (at least :data:`MIN_D1_ROWS` rows).
        u_min, u_max: command range, kPa (the actuator's).
        x_min, x_max: angle range, deg (the actuator's).
        init_data: D2, the controller's initial data (:attr:`initial_data`), or ``None``.
        name: plant name for logs.
        dt: control period, s; must match the datasets' sampling period.
        seed: seed of the sampling noise (re-applied by every ``reset()``).
        sample: sample ``x_{t+1} ~ N(μ, σ²)``; ``False`` returns the mean (deterministic).
        cache_path: the hyperparameter cache (``None``: always fit).
        gp_config: options of the true model's GP (default :class:`GPConfig`'s defaults, but
            on all of D1: no data budget, hyperparameters learned on all points).
        clip_margin: clip margin, as a fraction of the angle and pressure ranges.
        resolution: the valve's resolution, kPa (0 = no rounding).

    Attributes:
        model: the fitted :class:`GPDynamicsModel`.
        model_source: where its hyperparameters came from: ``"fit"``, ``"cache"`` (the file)
            or ``"memory"`` (fitted earlier in this process).
        fit_seconds: wall time of fitting or loading the model, s.
        rest_state: the state ``reset()`` returns, ``(nx,)``.
        initial_data: D2's transitions ``(X, U, Y)`` (``N x nx``, ``N x nu``, ``N x nx``), or
            ``None``; see the module docstring for what the loop does with them.
    """

    def __init__(
        self,
        dataset: ActuatorDataset,
        *,
        u_min: float,
        u_max: float,
        x_min: float,
        x_max: float,
        init_data: ActuatorDataset | None = None,
        name: str = "gp_surrogate",
        dt: float = 0.1,
        seed: int = 0,
        sample: bool = True,
        cache_path: str | Path | None = None,
        gp_config: GPConfig | None = None,
        clip_margin: float = 0.02,
        resolution: float = 1.0,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ConfigError("plant.dt", f"expected a finite value > 0, got {dt!r}")
        if not (math.isfinite(clip_margin) and clip_margin >= 0):
            raise ConfigError("plant.clip_margin", f"expected >= 0, got {clip_margin!r}")
        self.name, self.dt, self.seed, self.sample = name, float(dt), int(seed), bool(sample)
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.x_min, self.x_max = float(x_min), float(x_max)
        self.resolution = float(resolution)
        self.dataset_path = dataset.path
        self.init_dataset_path = None if init_data is None else init_data.path
        self._check_data("plant.dataset", dataset, MIN_D1_ROWS)
        if len(dataset) > MAX_D1_ROWS:
            raise ConfigError(
                "plant.dataset",
                f"{dataset.path or 'the dataset'} has {len(dataset)} rows; the "
                f"true model is an exact GP of at most {MAX_D1_ROWS} rows "
                f"(pmoloc.plants.surrogate.MAX_D1_ROWS: its fit grows as N^3 in time and N^2 "
                f"in memory, ~{_fit_gib(len(dataset)):.1f} GB here): use a part of the recording",
            )
        if init_data is not None:
            self._check_data("plant.init_dataset", init_data, MIN_D2_ROWS)
        states = dataset.states  # clip box: the actuator's ranges and D1's, plus a margin
        m = clip_margin * np.array([self.x_max - self.x_min, self.u_max - self.u_min])
        self._low = np.minimum([self.x_min, self.u_min], states.min(0)) - m
        self._high = np.maximum([self.x_max, self.u_max], states.max(0)) + m
        self.rest_state = np.clip(dataset.states[0], self._low, self._high)
        self.initial_data = None
        if init_data is not None:
            X, U, Y = init_data.transitions()
            for a in (X, U, Y):
                a.setflags(write=False)
            self.initial_data = (X, U, Y)
        if gp_config is not None and gp_config.history:
            raise ModelError(
                "the GP surrogate plant needs a model without history (GPConfig.history = 0)"
            )
        tic = time.perf_counter()
        ranges = (self.x_min, self.x_max, self.u_min, self.u_max)
        self.model, self.model_source = _fitted_model(
            dataset,
            ranges,
            gp_config or GPConfig(max_points=None, hyper_points=None),
            None if cache_path is None else Path(cache_path),
        )
        self.fit_seconds = time.perf_counter() - tic
        self.reset()

    def _check_data(self, key: str, d: ActuatorDataset, min_rows: int) -> None:
        bounds = DatasetBounds(self.u_min, self.u_max, self.x_min, self.x_max)
        try:
            d.validate(min_rows=min_rows, bounds=bounds)
        except DatasetError as exc:
            raise ConfigError(key, str(exc)) from None
        if abs(d.dt - self.dt) > 0.01 * self.dt:
            raise ConfigError(
                "plant.dt",
                f"{d.path or 'the dataset'} is sampled every {d.dt:g} s; the plant steps "
                f"dt = {self.dt:g} s (record at the plant's rate or set plant.dt)",
            )

    @property
    def u_bounds(self) -> tuple[float, float]:
        """The command range ``(u_min, u_max)``, kPa."""
        return self.u_min, self.u_max

    @property
    def state(self) -> np.ndarray:
        """The current state ``[angle_deg, pressure_kPa]`` (a copy)."""
        return self._x.copy()

    def predict(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The true model's one-step distribution (before sampling and clipping).

        Args:
            X: ``M x nx`` states (or ``(nx,)``), U: ``M x nu`` commands, kPa (as applied).

        Returns:
            ``M x nx`` mean next states and their variances (physical units).
        """
        U = np.asarray(U, float).reshape(-1, 1)
        X = np.broadcast_to(np.asarray(X, float), (len(U), NX))
        return self.model.predict(X, U)

    def reset(self) -> np.ndarray:
        """Return to the rest state and re-seed the sampling noise; returns ``(nx,)``."""
        self._rng = seeding.rng(self.seed, "surrogate")
        self._x = self.rest_state.copy()
        return self._x.copy()

    def step(self, u: float) -> np.ndarray:
        """Hold ``u`` kPa for ``dt``; return the next ``[angle_deg, pressure_kPa]``.

        Raises:
            PlantFault: if ``u`` is not a finite number.
        """
        u = parse_command(u, self.name)
        if self.resolution > 0:
            u = math.floor(u / self.resolution + 0.5) * self.resolution
        u = min(max(u, self.u_min), self.u_max)
        mean, var = self.model.predict(self._x, np.array([[u]]))
        x = mean[0]
        if self.sample:
            x = x + np.sqrt(var[0]) * self._rng.standard_normal(NX)
        self._x = np.clip(x, self._low, self._high)
        return self._x.copy()

    def state_dict(self) -> dict[str, Any]:
        """The state and the true model's hyperparameters, for logs and debugging."""
        return {
            "name": self.name,
            "state": self._x.tolist(),
            "dataset": str(self.dataset_path),
            "init_dataset": str(self.init_dataset_path),
            "model_source": self.model_source,
            "lengthscales": self.model.lengthscales.tolist(),
            "signal_var": self.model.signal_var.tolist(),
            "noise_var": self.model.noise_var.tolist(),
        }

    def close(self) -> None:
        """Nothing to release."""


# ---------------------------------------------------------------- true model and its cache
def _fit_gib(rows: int) -> float:
    """The fit's memory for ``rows`` samples, GB: 2.2 GB measured at 4,000 rows, as N²."""
    return 2.2 * (rows / 4000) ** 2


def _fitted_model(
    dataset: ActuatorDataset,
    ranges: tuple[float, float, float, float],
    config: GPConfig,
    cache_path: Path | None,
) -> tuple[GPDynamicsModel, str]:
    """The GP fitted on ``dataset``'s transitions: from memory, the cache file, or a fit."""
    tic = time.perf_counter()
    x_min, x_max, u_min, u_max = ranges
    X, U, Y = dataset.transitions()
    key = _cache_key(X, U, Y, ranges, config)
    memo = json.dumps(key, sort_keys=True)
    if memo in _MEMORY:
        _MEMORY.move_to_end(memo)
        return copy.copy(_MEMORY[memo]), "memory"  # own candidate cache, shared posterior
    model = GPDynamicsModel([x_min, u_min], [x_max, u_max], [u_min], [u_max], config)
    cached = _read_cache(cache_path, key) if cache_path is not None else None
    source = "fit"
    if cached is not None:  # factorise at the cached values, no optimisation
        model.config, model.hypers = dataclasses.replace(config, refit_iters=0), cached
        try:
            model.fit(X, U, Y)
            if torch.equal(model.hypers.flat(), cached.flat()):
                source = "cache"
            else:  # not finite at the cached values: fit() fell back to a cold start
                log.warning("%s: cached hyperparameters unusable; refitted", cache_path)
        except ModelError as exc:
            log.warning("%s: cached hyperparameters unusable (%s); refitting", cache_path, exc)
            model.hypers = None
        model.config = config
    if source == "fit":
        if model.hypers is None:
            log.info(
                "fitting the true-model GP on %d transitions of %s (cached in %s)",
                len(X),
                dataset.path or "the dataset",
                cache_path,
            )
            model.fit(X, U, Y)
        seconds = time.perf_counter() - tic
        log.info("fitted in %.1f s (NLL per point %.4f)", seconds, model.last_nll)
        if cache_path is not None:
            _write_cache(cache_path, key, model, seconds)
    # The true model is never refitted: drop fit()'s objective and its D x N² work array
    # (34 MB at N = 1199) so the kept models cost only their posterior (L, 23 MB each).
    model.objective = None
    _MEMORY[memo] = model
    while len(_MEMORY) > _MEMORY_SIZE:
        _MEMORY.popitem(last=False)
    return copy.copy(model), source


def clear_memory() -> None:
    """Forget the models fitted in this process (the next construction reads the file)."""
    _MEMORY.clear()


def _cache_key(X, U, Y, ranges, config: GPConfig) -> dict[str, Any]:
    """Everything the fitted hyperparameters depend on."""
    h = hashlib.sha256()
    for a in (X, U, Y):
        h.update(np.ascontiguousarray(a, dtype="<f8").tobytes())
    options = dataclasses.asdict(config)
    options.pop("refit_iters")  # irrelevant to a cold fit
    for name in ("max_points", "hyper_points"):  # all data: as before these options existed
        if options.get(name) is None:
            options.pop(name, None)
    if not options.get("history"):  # no history (the only kind supported): as before it
        options.pop("history", None)
    return {
        "format": CACHE_FORMAT,
        "training_data_sha256": h.hexdigest(),
        "num_transitions": len(X),
        "ranges": dict(zip(("x_min", "x_max", "u_min", "u_max"), map(float, ranges), strict=True)),
        "gp_config": options,
    }


def cache_path_for(dataset_path: Path) -> Path:
    """The cache file of a dataset: ``data/A/D1.csv`` -> ``data/A/D1.gp.json``."""
    return dataset_path.with_name(dataset_path.stem + ".gp.json")


def _read_cache(path: Path, key: dict[str, Any]) -> Hypers | None:
    """The cached hyperparameters if ``path`` holds a valid entry for ``key``, else ``None``."""
    try:
        entry = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        log.warning("%s: unreadable hyperparameter cache (%s); refitting", path, exc)
        return None
    if not isinstance(entry, dict) or {k: entry.get(k) for k in key} != key:
        log.info("%s: stale hyperparameter cache (data or options changed); refitting", path)
        return None
    try:
        h = entry["log_hyperparameters"]
        hypers = Hypers(
            torch.tensor(h["lengthscales"], dtype=torch.float64),
            torch.tensor(h["signal_var"], dtype=torch.float64),
            torch.tensor(h["noise_var_above_floor"], dtype=torch.float64),
        )
    except (KeyError, TypeError, ValueError, RuntimeError):
        log.warning("%s: malformed hyperparameter cache; refitting", path)
        return None
    E, D = NX, NX + 1
    ok = hypers.log_ls.shape == (E, D) and hypers.log_sf2.shape == hypers.log_sn2.shape == (E,)
    if not ok or not bool(torch.isfinite(hypers.flat()).all()):
        log.warning("%s: malformed hyperparameter cache; refitting", path)
        return None
    return hypers


def _write_cache(path: Path, key: dict[str, Any], model: GPDynamicsModel, seconds: float) -> None:
    h = model.hypers
    entry = {
        **key,
        "log_hyperparameters": {  # what the model is restored from (natural logs)
            "lengthscales": h.log_ls.tolist(),
            "signal_var": h.log_sf2.tolist(),
            "noise_var_above_floor": h.log_sn2.tolist(),
        },
        "readable": {  # for people: normalised units, rows = outputs [angle, pressure]
            "inputs": ["angle", "pressure", "u"],
            "lengthscales": model.lengthscales.tolist(),
            "signal_var": model.signal_var.tolist(),
            "noise_var": model.noise_var.tolist(),
        },
        "nll_per_point": model.last_nll,
        "fit_seconds": round(seconds, 2),
    }
    try:
        atomic_write(path, [json.dumps(entry, indent=1) + "\n"])
    except OSError as exc:  # a read-only data directory: run without the cache
        log.warning("cannot write the hyperparameter cache %s: %s", path, exc)


def resolve_path(path: str | Path) -> Path:
    """A config path: absolute as given, relative ones against the project root (not the cwd)."""
    p = Path(path).expanduser()
    return p if p.is_absolute() else PROJECT_ROOT / p


#: the builder moved to the factory, :mod:`pmoloc.config.builders`: served from here for one release
__getattr__ = forward(__name__, moved={"build_gp_surrogate": "pmoloc.config.builders.surrogate"})
