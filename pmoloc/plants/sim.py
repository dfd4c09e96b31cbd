"""Physical simulator of a soft pneumatic bending actuator (docs/plants.md, ``plant=sim``).

A proportional valve feeds a soft actuator whose bending angle is read by a flex sensor. The
plant is driven at a fixed period ``dt`` (default 0.1 s, 10 Hz) with a zero-order hold; inside
a period it is integrated with ``dt / substep`` exact-exponential substeps (default 5 ms).

``step(u)`` returns the measured state ``x``, shape ``(nx,)``:

========  =====  ==========================================================================
signal    unit   meaning
========  =====  ==========================================================================
``u``     kPa    valve pressure command (rounded to 1 kPa, clipped to ``[0, p_max]``)
``x[0]``  deg    measured bending angle (flex sensor)
``x[1]``  kPa    measured valve pressure (valve feedback)
========  =====  ==========================================================================

Equations (``h`` = substep, each lag integrated as ``x += (target - x)(1 - exp(-h/tau))``):

1. Valve: ``u_c = clip(round(u), 0, p_max)``, ``dp/dt = (u_c - p) / tau_valve``.
2. Prandtl-Ishlinskii hysteresis on ``p``: play operators
   ``F_r <- max(p - r, min(p + r, F_r))`` and effective pressure
   ``p_e = (1 - Σw) p + Σ w_i F_{r_i} + ½ Σ w_i r_i``. The resulting loop: at rest after reset
   (``F = 0``) ``p_e = ½ Σ w r``; loading from rest ``p_e = p - ½ Σ w r`` once ``p >= max r``;
   unloading ``p_e = p + 3/2 Σ w r`` once ``p <= p_top - 2 max r``. The loop is ``2 Σ w r`` wide
   in pressure (A 6.8, B 3.5, C 5.8 kPa); the offset halves the loading branch's lag behind
   ``p``. After unloading to 0, ``p_e = 3/2 Σ w r`` (C: 4.3 kPa > p0, a residual ~1.5° bend).
3. Static curve: ``s = clip((p_e - p0) / (p_max - p0), 0, 1)``,
   ``θ_s = θ_max (1 - exp(-c s)) / (1 - exp(-c))`` (``|c| < 1e-9``: ``θ_s = θ_max s``).
4. Blocking at ``θ_b`` with stiffness ratio ``κ`` and corner width ``w`` (deg):
   ``θ_s <- θ_s - κ/(1+κ) · w·log(1 + exp((θ_s - θ_b)/w))``; well above the block this is
   ``θ_b + (θ_s - θ_b)/(1+κ)``, well below it is ``θ_s`` (error ``< w·exp(-d/w)`` at ``d``
   degrees below).
5. Mechanics plus creep: ``dθ_f/dt = ((1 - f_c) θ_s - θ_f) / tau_mech``,
   ``dθ_c/dt = (f_c θ_s - θ_c) / tau_creep``, ``θ = θ_f + θ_c``.
6. Sensors, once per ``dt`` at the end of the period: angle ``(1 + g) θ + b + N(0, σ_θ²)``,
   pressure ``p + N(0, σ_p²)``; noise from the seed's ``plant_noise`` stream
   (:mod:`pmoloc.seeding`), re-seeded by ``reset()``.

Parameters are the fields of :class:`ActuatorPhysics`; :data:`ACTUATORS` holds the nominal
actuators A, B and C of docs/plants.md, and :meth:`ActuatorPhysics.unit` draws a fabrication unit.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np

from pmoloc import seeding
from pmoloc.errors import ConfigError
from pmoloc.plants import parse_command

_KEY = "actuator.physics."


@dataclass(frozen=True)
class ActuatorPhysics:
    """Physical parameters of one actuator (units: kPa, degrees, seconds).

    Attributes:
        p_max: maximum valve pressure, kPa (top of the ``u`` range).
        p0: pressure at which bending starts, kPa, in ``[0, p_max)``.
        theta_max: angle at ``p_max`` on the static curve, deg.
        curve: static-curve shape ``c`` (``< 0`` convex, ``> 0`` saturating, ``0`` linear).
        hysteresis_thresholds: play-operator thresholds ``r_i``, kPa.
        hysteresis_weights: play-operator weights ``w_i`` (``>= 0``, ``Σ w < 1``).
        tau_valve: valve time constant, s.
        tau_mech: fast mechanical time constant, s.
        creep_fraction: fraction ``f_c`` of the static angle reached by slow creep, in ``[0, 1)``.
        tau_creep: creep time constant, s.
        angle_noise: flex-sensor noise standard deviation ``σ_θ``, deg.
        pressure_noise: pressure-sensor noise standard deviation ``σ_p``, kPa.
        sensor_gain: relative flex-sensor gain error ``g`` (``> -1``).
        sensor_bias: flex-sensor offset ``b``, deg.
    """

    p_max: float
    p0: float
    theta_max: float
    curve: float
    hysteresis_thresholds: tuple[float, ...]
    hysteresis_weights: tuple[float, ...]
    tau_valve: float
    tau_mech: float
    creep_fraction: float
    tau_creep: float
    angle_noise: float
    pressure_noise: float
    sensor_gain: float = 0.0
    sensor_bias: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            try:
                if f.name.startswith("hysteresis_"):
                    value = tuple(float(v) for v in value)
                else:
                    value = float(value)
            except (TypeError, ValueError) as exc:
                raise ConfigError(_KEY + f.name, f"expected number(s), got {value!r}") from exc
            object.__setattr__(self, f.name, value)
        self.validate()

    def validate(self) -> None:
        """Check every field.

        Raises:
            ConfigError: naming the key (``actuator.physics.<field>``) of the first bad value.
        """
        r, w = self.hysteresis_thresholds, self.hysteresis_weights
        rules = [
            (f.name, all(map(math.isfinite, np.atleast_1d(getattr(self, f.name)))), "finite")
            for f in fields(self)
        ]
        positive = ("p_max", "theta_max", "tau_valve", "tau_mech", "tau_creep")
        rules += [(n, getattr(self, n) > 0, "> 0") for n in positive]
        rules += [
            ("p0", 0 <= self.p0 < self.p_max, f"a value in [0, p_max={self.p_max:g})"),
            ("hysteresis_weights", len(w) == len(r), f"one weight per threshold ({len(r)})"),
            ("hysteresis_thresholds", min(r, default=0.0) >= 0, "thresholds >= 0"),
            ("hysteresis_weights", min(w, default=0.0) >= 0, "weights >= 0"),
            ("hysteresis_weights", sum(w) < 1, "weights summing to < 1"),
            ("creep_fraction", 0 <= self.creep_fraction < 1, "a value in [0, 1)"),
            ("angle_noise", self.angle_noise >= 0, ">= 0"),
            ("pressure_noise", self.pressure_noise >= 0, ">= 0"),
            ("sensor_gain", self.sensor_gain > -1, "> -1"),
        ]
        for name, ok, expected in rules:
            if not ok:
                raise ConfigError(_KEY + name, f"expected {expected}, got {getattr(self, name)!r}")

    def unit(self, k: int) -> ActuatorPhysics:
        """Draw fabrication unit ``k`` (docs/plants.md, Fig. 6); reproducible by ``k``.

        Uniform perturbations, in this order: ``theta_max`` ×(1 ± 7 %), ``p0`` ± 3 kPa
        (clipped to ``>= 0``), ``curve`` ± 0.2, each weight ×(1 ± 20 %), ``tau_valve``,
        ``tau_mech``, ``tau_creep`` ×(1 ± 15 %) each, ``sensor_gain`` ± 0.02.

        Args:
            k: unit index (``>= 0``); every ``k`` is a different unit, none is the nominal.

        Returns:
            The perturbed parameters.
        """
        if int(k) != k or k < 0:
            raise ConfigError("plant.unit", f"expected an integer >= 0, got {k!r}")
        rng = seeding.rng(int(k), "fabrication")

        def u(a: float, n: int | None = None) -> Any:
            return rng.uniform(-a, a, n)

        theta_max = self.theta_max * (1 + u(0.07))
        p0 = max(0.0, self.p0 + u(3.0))
        curve = self.curve + u(0.2)
        weights = np.asarray(self.hysteresis_weights) * (1 + u(0.2, len(self.hysteresis_weights)))
        taus = np.array([self.tau_valve, self.tau_mech, self.tau_creep]) * (1 + u(0.15, 3))
        return replace(
            self,
            theta_max=float(theta_max),
            p0=float(p0),
            curve=float(curve),
            hysteresis_weights=tuple(float(w) for w in weights),
            tau_valve=float(taus[0]),
            tau_mech=float(taus[1]),
            tau_creep=float(taus[2]),
            sensor_gain=float(self.sensor_gain + u(0.02)),
        )


class SoftActuatorSim:
    """The simulator of docs/plants.md; implements :class:`pmoloc.types.Plant`.

    Args:
        physics: the actuator's parameters.
        name: plant name for logs.
        dt: control period, s; an integer multiple of ``substep``.
        substep: internal integration step, s (default 0.005, a sixth of the fastest time
            constant of the actuators in ``conf/actuator/``, 0.03 s).
        block_angle: angle ``θ_b`` of a blocking obstacle, deg; ``None`` for free bending.
        block_stiffness: contact stiffness relative to the actuator's, ``κ >= 0``. The default
            1.0 halves the slope above the block: actuator A blocked at 30° reaches about 78.6°
            at ``p_max`` (loading branch), so Fig. 8's 50° and 70° are reachable with margin.
        block_smoothing: softplus corner width ``w``, deg.
        seed: seed of the sensor-noise generator (re-applied by every ``reset()``).
    """

    def __init__(
        self,
        physics: ActuatorPhysics,
        *,
        name: str = "sim",
        dt: float = 0.1,
        substep: float = 0.005,
        block_angle: float | None = None,
        block_stiffness: float = 1.0,
        block_smoothing: float = 2.0,
        seed: int = 0,
    ) -> None:
        if not (math.isfinite(substep) and substep > 0):
            raise ConfigError("plant.substep", f"expected a finite value > 0, got {substep!r}")
        n = round(dt / substep) if math.isfinite(dt) else 0
        if n < 1 or abs(n * substep - dt) > 1e-9 * dt:
            raise ConfigError("plant.dt", f"expected a multiple of substep={substep}, got {dt!r}")
        if block_angle is not None and not math.isfinite(block_angle):
            raise ConfigError("plant.block_angle", f"expected a finite angle, got {block_angle}")
        if not (math.isfinite(block_stiffness) and block_stiffness >= 0):
            raise ConfigError("plant.block_stiffness", f"expected >= 0, got {block_stiffness}")
        if not (math.isfinite(block_smoothing) and block_smoothing > 0):
            raise ConfigError("plant.block_smoothing", f"expected > 0, got {block_smoothing}")
        self.physics, self.name, self.dt, self.substep = physics, name, float(dt), float(substep)
        self.block_angle = None if block_angle is None else float(block_angle)
        self.block_stiffness = float(block_stiffness)
        self.block_smoothing, self.seed, self._n = float(block_smoothing), int(seed), n
        ph, h = physics, self.substep
        self._a_v, self._a_m, self._a_c = (
            -math.expm1(-h / tau) for tau in (ph.tau_valve, ph.tau_mech, ph.tau_creep)
        )
        self._rw = tuple(zip(ph.hysteresis_thresholds, ph.hysteresis_weights, strict=True))
        self._lin = 1.0 - sum(ph.hysteresis_weights)
        self._off = 0.5 * sum(w * r for r, w in self._rw)
        self._inv_range = 1.0 / (ph.p_max - ph.p0)
        self._linear = abs(ph.curve) < 1e-9
        self._scale = ph.theta_max if self._linear else ph.theta_max / -math.expm1(-ph.curve)
        self._kk = block_stiffness / (1.0 + block_stiffness)
        self.reset()

    @property
    def u_bounds(self) -> tuple[float, float]:
        """The valve's command range ``(0, p_max)``, kPa."""
        return 0.0, self.physics.p_max

    @property
    def last_applied(self) -> float:
        """The command the valve holds, kPa: the last ``step``'s, rounded to 1 kPa and clipped
        to ``[0, p_max]`` (0 after ``reset``); the loop's ``u_applied`` column."""
        return self._cmd

    @property
    def true_angle(self) -> float:
        """The noise-free angle ``θ = θ_f + θ_c``, deg."""
        return self._tf + self._tc

    @property
    def true_pressure(self) -> float:
        """The noise-free valve pressure ``p``, kPa."""
        return self._p

    def _theta_s(self, pe: float) -> float:
        """Static curve plus blocking for an effective pressure ``pe`` (kPa) -> deg."""
        s = min(max((pe - self.physics.p0) * self._inv_range, 0.0), 1.0)
        th = self._scale * s if self._linear else -self._scale * math.expm1(-self.physics.curve * s)
        if self.block_angle is not None:
            w, x = self.block_smoothing, th - self.block_angle
            th -= self._kk * (x if x > 30.0 * w else w * math.log1p(math.exp(x / w)))
        return th

    def static_angle(self, p: float) -> float:
        """Noise-free steady-state angle for pressure ``p`` held from rest (loading branch).

        Args:
            p: held pressure, kPa (clipped to ``[0, p_max]``, not rounded).

        Returns:
            The angle, deg, that ``step`` settles to (before sensor gain, bias and noise).
        """
        p = min(max(float(p), 0.0), self.physics.p_max)
        pe = self._lin * p + self._off + sum(w * max(p - r, 0.0) for r, w in self._rw)
        return self._theta_s(pe)

    def reset(self) -> np.ndarray:
        """Vent to 0 kPa at rest, clear hysteresis memory, re-seed the noise; measured ``(nx,)``."""
        self._p = self._tf = self._tc = self._cmd = 0.0
        self._F = [0.0] * len(self._rw)
        self._rng = seeding.rng(self.seed, "plant_noise")
        self._noise, self._k = self._rng.standard_normal((256, 2)).tolist(), 0
        return self._measure()

    def _measure(self) -> np.ndarray:
        if self._k == len(self._noise):
            self._noise, self._k = self._rng.standard_normal((256, 2)).tolist(), 0
        na, npr = self._noise[self._k]
        self._k += 1
        ph = self.physics
        angle = (1.0 + ph.sensor_gain) * (self._tf + self._tc) + ph.sensor_bias
        return np.array([angle + ph.angle_noise * na, self._p + ph.pressure_noise * npr])

    def step(self, u: float) -> np.ndarray:
        """Hold command ``u`` (kPa) for ``dt``; return the measured ``[angle_deg, pressure_kPa]``.

        Raises:
            PlantFault: if ``u`` is not a finite number.
        """
        u = parse_command(u, "sim")
        ph = self.physics
        cmd = self._cmd = min(max(math.floor(u + 0.5), 0.0), ph.p_max)
        p, tf, tc, F, rw = self._p, self._tf, self._tc, self._F, self._rw
        a_v, a_m, a_c, lin, off = self._a_v, self._a_m, self._a_c, self._lin, self._off
        p0, inv, c, scale, linear = ph.p0, self._inv_range, ph.curve, self._scale, self._linear
        fc, fm = ph.creep_fraction, 1.0 - ph.creep_fraction
        tb, w, kk = self.block_angle, self.block_smoothing, self._kk
        blocked = tb is not None
        exp, expm1, log1p = math.exp, math.expm1, math.log1p
        for _ in range(self._n):
            p += (cmd - p) * a_v
            pe = lin * p + off
            for i, (r, wi) in enumerate(rw):
                f = F[i]
                if f < p - r:
                    f = F[i] = p - r
                elif f > p + r:
                    f = F[i] = p + r
                pe += wi * f
            s = (pe - p0) * inv
            s = 0.0 if s < 0.0 else min(s, 1.0)
            th = scale * s if linear else -scale * expm1(-c * s)
            if blocked:
                x = th - tb
                th -= kk * (x if x > 30.0 * w else w * log1p(exp(x / w)))
            tf += (fm * th - tf) * a_m
            tc += (fc * th - tc) * a_c
        self._p, self._tf, self._tc = p, tf, tc
        return self._measure()

    def state_dict(self) -> dict[str, Any]:
        """The internal state and parameters, for logs and debugging."""
        return {
            "name": self.name,
            "physics": asdict(self.physics),
            "command": self._cmd,
            "pressure": self._p,
            "theta_fast": self._tf,
            "theta_creep": self._tc,
            "play_operators": list(self._F),
            "block_angle": self.block_angle,
        }

    def close(self) -> None:
        """Nothing to release."""


ACTUATORS: dict[str, ActuatorPhysics] = {
    "A": ActuatorPhysics(
        p_max=120.0, p0=8.0, theta_max=130.0, curve=-0.8,
        hysteresis_thresholds=(4.0, 10.0, 20.0), hysteresis_weights=(0.10, 0.10, 0.10),
        tau_valve=0.03, tau_mech=0.04, creep_fraction=0.06, tau_creep=1.0,
        angle_noise=0.25, pressure_noise=0.3,
    ),
    "B": ActuatorPhysics(
        p_max=150.0, p0=20.0, theta_max=170.0, curve=0.3,
        hysteresis_thresholds=(4.0, 10.0, 20.0), hysteresis_weights=(0.06, 0.05, 0.05),
        tau_valve=0.03, tau_mech=0.03, creep_fraction=0.04, tau_creep=0.8,
        angle_noise=0.25, pressure_noise=0.3,
    ),
    "C": ActuatorPhysics(
        p_max=100.0, p0=3.0, theta_max=175.0, curve=-1.0,
        hysteresis_thresholds=(3.0, 7.0, 14.0), hysteresis_weights=(0.12, 0.12, 0.12),
        tau_valve=0.03, tau_mech=0.06, creep_fraction=0.08, tau_creep=1.5,
        angle_noise=0.3, pressure_noise=0.3,
    ),
}  # fmt: skip
"""Nominal parameters of the actuators A, B and C of docs/plants.md (sensor gain and bias 0)."""
