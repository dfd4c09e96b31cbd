"""NI-DAQmx backend of ``plant=hardware`` (docs/plants.md): the paper's rig.

An NI DAQ (the paper's USB-6009) drives a proportional pressure valve (SMC ITV2050) through one
analog output and reads two analog inputs, the valve's pressure monitor and a flex sensor, all
on demand (software-timed, once per control period):

=====================  ========  =============================================================
channel                config    calibration (linear: ``value = gain · volts + offset``)
=====================  ========  =============================================================
AO -> valve command    ``ao``    ``ao_calibration``: kPa per volt (ITV2050 0–10 V ↔ 0–900 kPa)
AI <- valve monitor    ``ai_p``  ``ai_pressure_calibration`` (ITV20x0 monitor 1–5 V ↔ 0–900 kPa)
AI <- flex sensor      ``ai_a``  ``ai_angle_calibration``: degrees; no default, calibrate yours
=====================  ========  =============================================================

A calibration is given as ``{gain, offset}`` or by two points ``{volts: [v0, v1], values: [y0,
y1]}``. The channel and calibration logic (:class:`LinearCalibration`, :class:`NidaqConfig`,
:func:`physical_channel`) is pure Python and needs no device; ``nidaqmx`` is imported only when
the rig opens (install with ``pip install "pmoloc[nidaq]"`` plus NI's NI-DAQmx driver).

No board watchdog: the USB-6009's analog output keeps its last voltage when this process dies
(``kill -9``, a crash) or stops, so the valve keeps its pressure; every catchable ending vents
(:mod:`pmoloc.plants.hardware`), but for the others such a rig needs a watchdog in hardware
(a relay on the valve's supply fed by a heartbeat output, a normally open dump valve).
``plant.watchdog_ms`` is refused with this backend.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

from pmoloc.errors import ConfigError, PlantFault

INSTALL_HINT = (
    'install it with: pip install "pmoloc[nidaq]" -- and NI\'s NI-DAQmx driver '
    "(ni.com/downloads, or `python -m nidaqmx installdriver`)"
)
TERMINALS = ("DEFAULT", "RSE", "NRSE", "DIFF", "PSEUDO_DIFF")
_OLD_NAMES = {"DIFF": "DIFFERENTIAL", "PSEUDO_DIFF": "PSEUDODIFFERENTIAL"}  # nidaqmx < 0.6


def import_nidaqmx() -> Any:
    """Import ``nidaqmx`` or raise a PlantFault that says how to install it."""
    try:
        import nidaqmx
        import nidaqmx.constants  # noqa: F401  (TerminalConfiguration)
    except ImportError as exc:
        raise PlantFault(
            f"plant=hardware backend=nidaqmx needs the nidaqmx package ({exc}); {INSTALL_HINT}"
        ) from None
    return nidaqmx


@dataclass(frozen=True)
class LinearCalibration:
    """``value = gain · volts + offset`` (kPa or degrees per volt)."""

    gain: float
    offset: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain) and self.gain != 0 and math.isfinite(self.offset)):
            raise ValueError(f"gain must be finite and non-zero, offset finite: {self}")

    def to_value(self, volts: float) -> float:
        return self.gain * float(volts) + self.offset

    def to_volts(self, value: float) -> float:
        return (float(value) - self.offset) / self.gain

    @classmethod
    def two_point(cls, volts: Sequence[float], values: Sequence[float]) -> LinearCalibration:
        """The line through ``(v0, y0)`` and ``(v1, y1)``."""
        (v0, v1), (y0, y1) = map(float, volts), map(float, values)
        gain = (y1 - y0) / (v1 - v0)
        return cls(gain, y0 - gain * v0)

    @classmethod
    def from_config(cls, section: Any, key: str) -> LinearCalibration:
        """From ``{gain, offset}`` or ``{volts: [v0, v1], values: [y0, y1]}``.

        Raises:
            ConfigError: naming ``key`` (or ``key.<field>``) for a malformed calibration.
        """
        if isinstance(section, LinearCalibration):
            return section
        if not isinstance(section, Mapping):
            raise ConfigError(
                key,
                f"expected {{gain, offset}} or {{volts: [v0, v1], values: [y0, y1]}}, got "
                f"{section!r}",
            )
        s = dict(section)
        shapes = ({"gain"}, {"gain", "offset"}, {"volts", "values"})
        if set(s) not in shapes:
            raise ConfigError(
                key, f"expected keys gain[, offset] or volts, values; got {sorted(s)}"
            )
        try:
            if "gain" in s:
                return cls(float(s["gain"]), float(s.get("offset", 0.0)))
            for k in ("volts", "values"):
                if not (isinstance(s[k], Sequence) and len(s[k]) == 2):
                    raise ConfigError(f"{key}.{k}", f"expected two numbers, got {s[k]!r}")
            if float(s["volts"][0]) == float(s["volts"][1]):
                raise ConfigError(f"{key}.volts", f"the two voltages must differ: {s['volts']}")
            return cls.two_point(s["volts"], s["values"])
        except ConfigError:
            raise
        except (TypeError, ValueError) as exc:
            raise ConfigError(key, f"not a valid linear calibration: {exc}") from None


def physical_channel(device: str, channel: str) -> str:
    """``("Dev1", "ao0") -> "Dev1/ao0"``; a channel that names its device is kept."""
    channel = str(channel).strip()
    if not channel:
        raise ValueError("empty channel name")
    return channel if "/" in channel else f"{str(device).strip()}/{channel}"


@dataclass(frozen=True)
class NidaqConfig:
    """Channels, ranges and calibrations (config ``plant.nidaqmx``; defaults: USB-6009 + ITV2050).

    Attributes:
        device: the device name in NI MAX.
        ao_channel, ai_pressure_channel, ai_angle_channel: channels (``ao0`` or ``Dev1/ao0``).
        ao_calibration: command kPa per AO volt (default 0–10 V ↔ 0–900 kPa).
        ai_pressure_calibration: monitor volts -> kPa (default 1–5 V ↔ 0–900 kPa).
        ai_angle_calibration: flex-sensor volts -> deg (required: no universal default).
        ao_min_v, ao_max_v: AO range, V (USB-6009: 0–5 V, i.e. up to 450 kPa on an ITV2050).
        ai_min_v, ai_max_v: AI range, V.
        terminal: AI terminal configuration, one of :data:`TERMINALS`.
    """

    ai_angle_calibration: LinearCalibration
    device: str = "Dev1"
    ao_channel: str = "ao0"
    ai_pressure_channel: str = "ai0"
    ai_angle_channel: str = "ai1"
    ao_calibration: LinearCalibration = field(default=LinearCalibration(90.0))
    ai_pressure_calibration: LinearCalibration = field(default=LinearCalibration(225.0, -225.0))
    ao_min_v: float = 0.0
    ao_max_v: float = 5.0
    ai_min_v: float = -10.0
    ai_max_v: float = 10.0
    terminal: str = "RSE"

    @classmethod
    def from_config(cls, section: Mapping[str, Any], prefix: str = "plant.nidaqmx") -> NidaqConfig:
        """Validate a config section; a bad value raises :class:`ConfigError` naming the key."""
        s, known = dict(section), {f.name for f in fields(cls)}
        for key in s:
            if key not in known:
                raise ConfigError(
                    f"{prefix}.{key}", f"unknown key (expected one of {sorted(known)})"
                )
        if s.get("ai_angle_calibration") is None:
            raise ConfigError(
                f"{prefix}.ai_angle_calibration",
                "set your flex sensor's calibration, e.g. {volts: [1.2, 2.9], values: [0, 90]}",
            )
        for key in ("ao_calibration", "ai_pressure_calibration", "ai_angle_calibration"):
            if s.get(key) is not None:
                s[key] = LinearCalibration.from_config(s[key], f"{prefix}.{key}")
            else:
                s.pop(key, None)
        for key in ("ao_min_v", "ao_max_v", "ai_min_v", "ai_max_v"):
            v = s.get(key, 0.0)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{prefix}.{key}", f"expected a number, got {v!r}")
        cfg = cls(**s)
        for key in ("device", "ao_channel", "ai_pressure_channel", "ai_angle_channel"):
            if not isinstance(getattr(cfg, key), str) or not getattr(cfg, key).strip():
                raise ConfigError(f"{prefix}.{key}", f"expected a non-empty name, got {s[key]!r}")
        if not cfg.ao_min_v < cfg.ao_max_v:
            raise ConfigError(f"{prefix}.ao_min_v", "ao_min_v must be < ao_max_v")
        if not cfg.ai_min_v < cfg.ai_max_v:
            raise ConfigError(f"{prefix}.ai_min_v", "ai_min_v must be < ai_max_v")
        if str(cfg.terminal).upper() not in TERMINALS:
            raise ConfigError(
                f"{prefix}.terminal", f"expected one of {TERMINALS}, got {cfg.terminal!r}"
            )
        return cfg

    @property
    def channels(self) -> dict[str, str]:
        """Physical channel names: ``ao``, ``ai_pressure``, ``ai_angle``."""
        return {
            "ao": physical_channel(self.device, self.ao_channel),
            "ai_pressure": physical_channel(self.device, self.ai_pressure_channel),
            "ai_angle": physical_channel(self.device, self.ai_angle_channel),
        }

    def command_volts(self, kpa: float) -> tuple[float, float]:
        """AO volts for ``kpa`` (clipped to the AO range) and the pressure they command, kPa."""
        volts = min(max(self.ao_calibration.to_volts(kpa), self.ao_min_v), self.ao_max_v)
        return volts, self.ao_calibration.to_value(volts)

    def vent_volts(self) -> float:
        """AO volts for 0 kPa (clipped to the AO range)."""
        return self.command_volts(0.0)[0]

    def reading(self, pressure_volts: float, angle_volts: float) -> tuple[float, float]:
        """``(pressure_kPa, angle_deg)`` from the two AI voltages."""
        return (
            self.ai_pressure_calibration.to_value(pressure_volts),
            self.ai_angle_calibration.to_value(angle_volts),
        )


class NidaqRig:
    """The DAQ rig; implements :class:`pmoloc.plants.rig_config.RigBackend`.

    Args:
        config: channels and calibrations.
        nidaqmx_module: the ``nidaqmx`` module (default: imported by ``open()``); tests pass
            a fake.
    """

    def __init__(self, config: NidaqConfig, *, nidaqmx_module: Any = None) -> None:
        self.config, self._nd = config, nidaqmx_module
        self.name = f"nidaqmx {config.device}"
        self._ao: Any = None
        self._ai: Any = None

    def open(self) -> None:
        nd = self._nd if self._nd is not None else import_nidaqmx()
        cfg, ch = self.config, self.config.channels
        try:
            terminal = _terminal(nd, cfg.terminal)
            self._ao = nd.Task()
            self._ao.ao_channels.add_ao_voltage_chan(
                ch["ao"], min_val=cfg.ao_min_v, max_val=cfg.ao_max_v
            )
            self._ai = nd.Task()
            for name in (ch["ai_pressure"], ch["ai_angle"]):
                self._ai.ai_channels.add_ai_voltage_chan(
                    name, terminal_config=terminal, min_val=cfg.ai_min_v, max_val=cfg.ai_max_v
                )
        except Exception as exc:
            self.close()
            raise PlantFault(
                f"{self.name}: cannot create the DAQ tasks on {sorted(ch.values())}: {exc} "
                f"(is the NI-DAQmx driver installed and the device named {cfg.device!r} in NI MAX?)"
            ) from None

    def set_pressure(self, kpa: float) -> float:
        volts, applied = self.config.command_volts(kpa)
        self._task("ao").write(volts)
        return applied

    def read(self) -> tuple[float, float]:
        values = self._task("ai").read()
        if not (isinstance(values, Sequence) and len(values) == 2):
            raise PlantFault(f"{self.name}: expected two AI voltages, got {values!r}")
        return self.config.reading(values[0], values[1])

    def vent(self) -> None:
        self._task("ao").write(self.config.vent_volts())

    def close(self) -> None:
        for attr in ("_ai", "_ao"):
            task, _ = getattr(self, attr), setattr(self, attr, None)
            if task is not None:
                try:
                    task.close()
                except Exception:  # the device is gone; nothing left to release
                    pass

    def _task(self, which: str) -> Any:
        task = self._ao if which == "ao" else self._ai
        if task is None:
            raise PlantFault(f"{self.name}: the DAQ tasks are not open")
        return task


def _terminal(nd: Any, name: str) -> Any:
    """``nidaqmx.constants.TerminalConfiguration.<name>`` under old and new member names."""
    enum = nd.constants.TerminalConfiguration
    name = str(name).upper()
    for candidate in (name, _OLD_NAMES.get(name, name)):
        if hasattr(enum, candidate):
            return getattr(enum, candidate)
    raise PlantFault(f"nidaqmx has no terminal configuration {name!r}")
