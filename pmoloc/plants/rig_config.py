"""The configuration of a rig (``plant=hardware``): the device interface every backend
implements (:class:`RigBackend`), the schedule and safety options (:class:`HardwareOptions`),
and the parsing of the ``plant`` config section (:func:`rig_from_config`). The plant that
drives a rig is :mod:`pmoloc.plants.hardware`; docs/plants.md describes the rig.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, Protocol, runtime_checkable

from pmoloc.errors import ConfigError, PlantFault

#: The shortest control period of a rig, s. One period is a ``SET`` and a ``READ`` round trip
#: plus the loop's own work; on the pseudo-terminal emulator a pair takes 0.3 ms (median) to
#: 5 ms (p99, a loaded 2-core machine), and a USB-serial adapter adds 1 ms (CDC-ACM) to 16 ms
#: (an FTDI chip's default latency timer) per reply: below 20 ms the schedule would be missed.
MIN_DT_S = 0.02


@runtime_checkable
class RigBackend(Protocol):
    """The device side of :class:`~pmoloc.plants.hardware.HardwarePlant`; every failure raises
    an exception.

    ``open()`` connects (and handshakes); ``set_pressure(kPa)`` commands the valve and returns
    the pressure actually applied; ``read()`` samples the sensors now, ``(pressure_kPa,
    angle_deg)``; ``vent()`` commands 0 kPa at once; ``close()`` releases the device
    (idempotent; the plant vents first). ``name`` names the device in messages
    (``"serial /dev/ttyACM0"``, ``"nidaqmx Dev1"``).
    """

    name: str

    def open(self) -> None: ...
    def set_pressure(self, kpa: float) -> float: ...
    def read(self) -> tuple[float, float]: ...
    def vent(self) -> None: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class HardwareOptions:
    """Schedule and safety options of :class:`~pmoloc.plants.hardware.HardwarePlant` (config
    ``plant.*``).

    Attributes:
        dt: control period, s.
        safety_margin_deg: allowed excursion beyond ``[x_min, x_max]`` before venting, deg.
        pressure_margin_kpa: allowed pressure feedback above ``u_max`` before venting, kPa.
        settle_s: how long ``reset()`` waits vented for the actuator to relax, s.
        stuck_steps: a valve whose pressure misses the command for more than this many
            consecutive periods is stuck (0 disables the check).
        stuck_tolerance_kpa: the miss that counts, ``|pressure − applied command|``, kPa.
        watch_idle: keep the command held (re-sent) and sampling (and checking) at ``dt``
            while the caller is away.
        safe_pressure_kpa: a vent is verified when the pressure feedback reads at most this,
            kPa (above the sensor's noise and offset: 0.3 kPa on the emulator, about 1 % of
            full scale on an ITV monitor).
        vent_timeout_s: how long a vent's read-back waits for ``safe_pressure_kpa``, s.
        applied_tolerance_kpa: the largest ``|applied − commanded|`` the board's echo of
            ``SET`` may show, kPa (the command is already rounded to the valve's 1 kPa).
    """

    dt: float = 0.1
    safety_margin_deg: float = 10.0
    pressure_margin_kpa: float = 20.0
    settle_s: float = 2.0
    stuck_steps: int = 10
    stuck_tolerance_kpa: float = 15.0
    watch_idle: bool = True
    safe_pressure_kpa: float = 5.0
    vent_timeout_s: float = 2.0
    applied_tolerance_kpa: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v, key = getattr(self, f.name), f"plant.{f.name}"
            if f.name == "watch_idle":
                if not isinstance(v, bool):
                    raise ConfigError(key, f"expected true or false, got {v!r}")
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(key, f"expected a finite number, got {v!r}")
            elif v < 0 or (f.name == "dt" and v == 0):
                raise ConfigError(key, f"expected a value {'>' if f.name == 'dt' else '>='} 0: {v}")
            elif f.name == "stuck_steps" and v != int(v):
                raise ConfigError(key, f"expected an integer, got {v!r}")
        if self.dt < MIN_DT_S:
            raise ConfigError(
                "plant.dt",
                f"expected a control period >= {MIN_DT_S:g} s for a rig (a SET and a "
                f"READ round trip each period: pmoloc.plants.rig_config.MIN_DT_S), got {self.dt:g}",
            )


WATCHDOG_PERIODS = 5  #: the shortest ``plant.watchdog_ms`` allowed, in control periods


def rig_from_config(section: Mapping[str, Any]) -> tuple[RigBackend, HardwareOptions]:
    """The backend and options of ``plant=hardware`` from its config section (see
    ``conf/plant/hardware.yaml``). No device is touched.

    Args:
        section: the ``plant`` section (``name``, ``backend``, ``port``, ...).

    Raises:
        ConfigError: naming the key: an unknown key or backend, a missing ``plant.port`` for
            ``backend=serial``, a ``plant.watchdog_ms`` shorter than
            :data:`WATCHDOG_PERIODS` periods (or set for nidaqmx), a bad calibration, nidaqmx
            not installed.
    """
    from pmoloc.plants import nidaq_rig, serial_rig

    s = dict(section)
    s.pop("_target_", None)  # the config's import path of this builder
    s.pop("name", None)
    s.pop("realtime", None)  # read by the loop config (loop.background_learning)
    backend_name = s.pop("backend", "serial")
    serial_cfg = {k: s.pop(k) for k in serial_rig.CONFIG_KEYS if k in s}
    nidaq_cfg = s.pop("nidaqmx", None) or {}
    known = {f.name for f in fields(HardwareOptions)}
    for key in s:
        if key not in known:
            allowed = sorted(known | set(serial_rig.CONFIG_KEYS) | {"name", "backend", "nidaqmx"})
            raise ConfigError(f"plant.{key}", f"unknown key for plant=hardware ({allowed})")
    options = HardwareOptions(**s)
    backend: RigBackend
    if backend_name == "serial":
        backend = serial_rig.SerialRig.from_config(serial_cfg, "plant")
        shortest = 1e3 * WATCHDOG_PERIODS * options.dt
        if 0 < backend.watchdog_ms < shortest:
            raise ConfigError(
                "plant.watchdog_ms",
                f"expected 0 (off) or at least {WATCHDOG_PERIODS} periods, "
                f"{shortest:g} ms at dt={options.dt:g} s (shorter, the board would vent between "
                f"ordinary steps), got {backend.watchdog_ms}",
            )
    elif backend_name == "nidaqmx" and serial_cfg.get("watchdog_ms"):
        raise ConfigError(
            "plant.watchdog_ms",
            "the nidaqmx backend has no board watchdog (the USB-6009 holds "
            "its last output): set 0, and give the rig a hardware one",
        )
    elif backend_name == "nidaqmx":
        config = nidaq_rig.NidaqConfig.from_config(nidaq_cfg, "plant.nidaqmx")
        try:
            nidaq_rig.import_nidaqmx()
        except PlantFault as exc:
            raise ConfigError("plant.backend", str(exc)) from None
        backend = nidaq_rig.NidaqRig(config)
    else:
        raise ConfigError("plant.backend", f"expected 'serial' or 'nidaqmx', got {backend_name!r}")
    return backend, options
