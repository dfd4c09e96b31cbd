"""Reference trajectories (docs/references.md): one segment of reference angles per iteration.

A reference yields its iterations as a list of 1-D arrays, one array per iteration and one
value (deg) per control step of period ``dt``:

* :class:`RandomSteps` (``random_steps``): ``num_steps`` constant commands, uniform in
  ``[low, high]``, seeded -- the paper's reference;
* :class:`Steps` (``steps``): one constant command per given value;
* :class:`Varying` (``varying``): steps, sines and ramps of varying shape (Fig. 7).

Invalid arguments raise :class:`pmoloc.errors.ConfigError` naming the config key
(``reference.num_steps`` ...); :meth:`validate` / :func:`check_range` check the reference
against the actuator's angle range ``[x_min, x_max]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from pmoloc import seeding
from pmoloc.errors import ConfigError


@runtime_checkable
class Reference(Protocol):
    """A reference trajectory split into iterations.

    Attributes:
        name: the config-group name (``"random_steps"``, ``"steps"``, ``"varying"``).
    """

    name: str

    def segments(self, dt: float) -> list[np.ndarray]:
        """Reference angles (deg) per iteration, one ``T_i``-array per iteration."""
        ...

    def validate(self, x_min: float, x_max: float) -> None:
        """Raise ``ConfigError`` if the reference leaves the angle range ``[x_min, x_max]``."""
        ...


def num_samples(duration_s: float, dt: float, key: str = "reference.step_duration_s") -> int:
    """Control steps in a segment: ``round(duration_s / dt)``, at least one.

    Raises:
        ConfigError: if ``dt`` is not positive or ``duration_s < dt``.
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise ConfigError("loop.dt", f"expected a positive control period, got {dt}")
    if not duration_s >= dt * (1.0 - 1e-9):
        raise ConfigError(key, f"expected a duration >= dt = {dt} s, got {duration_s} s")
    return max(1, int(round(duration_s / dt)))


def check_range(
    reference: Sequence[np.ndarray] | np.ndarray | Sequence[float],
    x_min: float,
    x_max: float,
    key: str | None = None,
) -> None:
    """Check that every reference angle lies in the actuator's range ``[x_min, x_max]``.

    Args:
        reference: a list of segments, or a flat array / sequence of values (deg).
        x_min: lower angle bound of the actuator (deg).
        x_max: upper angle bound of the actuator (deg).
        key: the config key to blame; by default ``reference.low`` for a value below
            ``x_min`` and ``reference.high`` for one above ``x_max``.

    Raises:
        ConfigError: naming ``key`` if a value is outside the range or not finite.
    """
    if isinstance(reference, np.ndarray):
        parts = [reference.ravel()]
    else:
        parts = [np.atleast_1d(np.asarray(s, dtype=float)).ravel() for s in reference]
    values = np.concatenate(parts) if parts else np.empty(0)
    if values.size == 0:
        return
    if not np.all(np.isfinite(values)):
        raise ConfigError(key or "reference", "reference contains non-finite values")
    lo, hi = float(values.min()), float(values.max())
    if lo < x_min:
        raise ConfigError(
            key or "reference.low",
            f"reference reaches {lo:g} deg, below the actuator's x_min = {x_min:g} deg",
        )
    if hi > x_max:
        raise ConfigError(
            key or "reference.high",
            f"reference reaches {hi:g} deg, above the actuator's x_max = {x_max:g} deg",
        )


def _check_positive(key: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ConfigError(key, f"expected a positive number, got {value}")
    return value


def _check_bounds(low: float, high: float) -> tuple[float, float]:
    low, high = float(low), float(high)
    if not math.isfinite(low):
        raise ConfigError("reference.low", f"expected a finite angle, got {low}")
    if not (math.isfinite(high) and high > low):
        raise ConfigError("reference.high", f"expected a finite angle > low = {low}, got {high}")
    return low, high


def _check_interval(key: str, interval: Sequence[float]) -> tuple[float, float]:
    a, b = (float(v) for v in interval)
    if not (math.isfinite(a) and math.isfinite(b) and 0.0 < a <= b):
        raise ConfigError(key, f"expected an interval (a, b) with 0 < a <= b, got {interval}")
    return a, b


def _check_seed(seed: int) -> int:
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ConfigError("reference.seed", f"expected a non-negative integer, got {seed!r}")
    return int(seed)


class Steps:
    """A given list of step commands, one command per iteration.

    Args:
        values: the commanded angles (deg), one per iteration.
        step_duration_s: duration of each command (s).
    """

    name = "steps"

    def __init__(self, values: Sequence[float], step_duration_s: float = 3.0) -> None:
        try:
            vals = np.atleast_1d(np.asarray(values, dtype=float))
            if vals.ndim != 1:  # [[1, 2]] is not two steps: refuse, do not flatten
                raise ValueError("nested")
        except (TypeError, ValueError):
            raise ConfigError(
                "reference.values", f"expected a list of angles, got {values!r}"
            ) from None
        if vals.size == 0 or not np.all(np.isfinite(vals)):
            raise ConfigError("reference.values", f"expected finite angles, got {values!r}")
        self.values = vals
        self.step_duration_s = _check_positive("reference.step_duration_s", step_duration_s)

    def segments(self, dt: float) -> list[np.ndarray]:
        """One constant array of ``round(step_duration_s / dt)`` samples per value."""
        n = num_samples(self.step_duration_s, dt)
        return [np.full(n, v) for v in self.values]

    def validate(self, x_min: float, x_max: float) -> None:
        """Raise ``ConfigError('reference.values', ...)`` if a value leaves the range."""
        check_range(self.values, x_min, x_max, key="reference.values")

    def __repr__(self) -> str:
        return f"Steps(values={self.values.tolist()}, step_duration_s={self.step_duration_s})"


class RandomSteps(Steps):
    """The paper's reference: random step commands, one command per iteration.

    Amplitudes are drawn uniformly from ``[low, high]`` from the seed's ``reference`` stream
    (:mod:`pmoloc.seeding`).
    The defaults of ``low``/``high`` are Table I's angle range, 0-130 deg.

    Args:
        num_steps: number of step commands (iterations), ``≥ 1``.
        step_duration_s: duration of each command (s); the paper's 3 s.
        low: lowest commanded angle (deg).
        high: highest commanded angle (deg).
        seed: seed of the amplitude draw.
    """

    name = "random_steps"

    def __init__(
        self,
        num_steps: int,
        step_duration_s: float = 3.0,
        low: float = 0.0,
        high: float = 130.0,
        seed: int = 0,
    ) -> None:
        if isinstance(num_steps, bool) or int(num_steps) != num_steps or num_steps < 1:
            raise ConfigError("reference.num_steps", f"expected an integer >= 1, got {num_steps!r}")
        self.num_steps = int(num_steps)
        self.low, self.high = _check_bounds(low, high)
        self.seed = _check_seed(seed)
        rng = seeding.rng(self.seed, "reference")
        super().__init__(rng.uniform(self.low, self.high, self.num_steps), step_duration_s)

    def validate(self, x_min: float, x_max: float) -> None:
        """Raise ``ConfigError`` naming ``reference.low`` / ``reference.high`` if out of range."""
        check_range([self.low, self.high], x_min, x_max)

    def __repr__(self) -> str:
        return (
            f"RandomSteps(num_steps={self.num_steps}, step_duration_s={self.step_duration_s}, "
            f"low={self.low}, high={self.high}, seed={self.seed})"
        )


class Varying:
    """Fig. 7: steps, sines and ramps of varying shape, one segment per iteration.

    Segments come in the paper's order: ``num_steps`` steps (lengths uniform in
    ``step_lengths_s``, amplitudes uniform in ``[low, high]``), then ``num_sines`` sines
    ``c + A sin(2π t / P)`` (``A`` uniform in ``sine_amplitudes_deg`` but at most half the
    range, ``P`` uniform in ``sine_periods_s``, centre ``c`` drawn so that the sine stays in
    ``[low, high]``, each ``sine_duration_s`` long), then ``num_ramps`` ramps starting where the
    previous segment ended and heading towards the farther bound (slopes uniform in
    ``ramp_slopes_deg_s``, reduced where needed so that the ramp stays in range, each
    ``ramp_duration_s`` long). The defaults give 4 + 3 + 3 segments, about 40 s. All draws
    come from the seed's ``reference`` stream (:mod:`pmoloc.seeding`).

    Args:
        low: lowest reference angle (deg).
        high: highest reference angle (deg).
        seed: seed of all draws.
        num_steps: number of step segments.
        num_sines: number of sine segments.
        num_ramps: number of ramp segments.
        step_lengths_s: interval of step durations (s).
        sine_amplitudes_deg: interval of sine amplitudes (deg).
        sine_periods_s: interval of sine periods (s).
        sine_duration_s: duration of each sine segment (s).
        ramp_slopes_deg_s: interval of ramp slopes (deg/s, magnitude).
        ramp_duration_s: duration of each ramp segment (s).
    """

    name = "varying"

    def __init__(
        self,
        low: float = 0.0,
        high: float = 160.0,
        seed: int = 0,
        num_steps: int = 4,
        num_sines: int = 3,
        num_ramps: int = 3,
        step_lengths_s: Sequence[float] = (2.0, 4.0),
        sine_amplitudes_deg: Sequence[float] = (15.0, 40.0),
        sine_periods_s: Sequence[float] = (2.0, 6.0),
        sine_duration_s: float = 6.0,
        ramp_slopes_deg_s: Sequence[float] = (10.0, 40.0),
        ramp_duration_s: float = 3.0,
    ) -> None:
        self.low, self.high = _check_bounds(low, high)
        self.seed = _check_seed(seed)
        counts = {"num_steps": num_steps, "num_sines": num_sines, "num_ramps": num_ramps}
        for key, n in counts.items():
            if isinstance(n, bool) or int(n) != n or n < 0:
                raise ConfigError(f"reference.{key}", f"expected an integer >= 0, got {n!r}")
        if sum(counts.values()) < 1:
            raise ConfigError("reference.num_steps", "expected at least one segment in total")
        self.num_steps, self.num_sines, self.num_ramps = (int(n) for n in counts.values())
        self.step_lengths_s = _check_interval("reference.step_lengths_s", step_lengths_s)
        self.sine_amplitudes_deg = _check_interval(
            "reference.sine_amplitudes_deg", sine_amplitudes_deg
        )
        self.sine_periods_s = _check_interval("reference.sine_periods_s", sine_periods_s)
        self.sine_duration_s = _check_positive("reference.sine_duration_s", sine_duration_s)
        self.ramp_slopes_deg_s = _check_interval("reference.ramp_slopes_deg_s", ramp_slopes_deg_s)
        self.ramp_duration_s = _check_positive("reference.ramp_duration_s", ramp_duration_s)

    @property
    def kinds(self) -> tuple[str, ...]:
        """The kind of each segment: ``"step"``, ``"sine"`` or ``"ramp"``."""
        return ("step",) * self.num_steps + ("sine",) * self.num_sines + ("ramp",) * self.num_ramps

    def segments(self, dt: float) -> list[np.ndarray]:
        """Draw the segments; the same ``seed`` and ``dt`` give the same arrays."""
        rng = seeding.rng(self.seed, "reference")
        span = self.high - self.low
        out: list[np.ndarray] = []
        for _ in range(self.num_steps):
            n = num_samples(rng.uniform(*self.step_lengths_s), dt, "reference.step_lengths_s")
            out.append(np.full(n, rng.uniform(self.low, self.high)))
        n_sine = num_samples(self.sine_duration_s, dt, "reference.sine_duration_s")
        for _ in range(self.num_sines):
            amp = min(rng.uniform(*self.sine_amplitudes_deg), span / 2.0)
            period = rng.uniform(*self.sine_periods_s)
            centre = rng.uniform(self.low + amp, self.high - amp)
            out.append(centre + amp * np.sin(2.0 * np.pi * dt * np.arange(n_sine) / period))
        n_ramp = num_samples(self.ramp_duration_s, dt, "reference.ramp_duration_s")
        start = float(out[-1][-1]) if out else self.low
        for _ in range(self.num_ramps):
            up = (self.high - start) >= (start - self.low)
            room = (self.high - start) if up else (start - self.low)
            slope = min(rng.uniform(*self.ramp_slopes_deg_s), room / (dt * max(n_ramp - 1, 1)))
            ramp = start + (1.0 if up else -1.0) * slope * dt * np.arange(n_ramp)
            out.append(np.clip(ramp, self.low, self.high))
            start = float(ramp[-1])
        return out

    def validate(self, x_min: float, x_max: float) -> None:
        """Raise ``ConfigError`` naming ``reference.low`` / ``reference.high`` if out of range."""
        check_range([self.low, self.high], x_min, x_max)

    def __repr__(self) -> str:
        return f"Varying(low={self.low}, high={self.high}, seed={self.seed}, kinds={self.kinds})"
