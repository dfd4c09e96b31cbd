"""``plant=hardware``: a real rig behind the :class:`~pmoloc.types.Plant` interface.

The rig, its backends and its serial protocol are described in docs/plants.md.

One plant, two backends (:class:`~pmoloc.plants.rig_config.RigBackend`): ``serial`` (a
microcontroller speaking the line protocol of :mod:`pmoloc.plants.serial_rig`;
:mod:`pmoloc.plants.emulator` is one without a rig) and ``nidaqmx``
(:mod:`pmoloc.plants.nidaq_rig`, the paper's NI USB-6009 + SMC ITV2050).

========  =====  ==========================================================================
signal    unit   meaning
========  =====  ==========================================================================
``u``     kPa    valve command: clamped to ``[u_min, u_max]``, rounded to 1 kPa, held for dt
``x[0]``  deg    flex-sensor angle, sampled at the end of the period
``x[1]``  kPa    valve pressure feedback, sampled with it
========  =====  ==========================================================================

Real time. ``step(u)`` sends ``u`` at once and reads the sensors at the next tick of an
absolute ``time.monotonic`` schedule; a late step is counted, logged and re-anchored
(:attr:`HardwarePlant.last_late_ms`, the ``late_ms`` column; :meth:`HardwarePlant.timing_stats`),
and between steps an idle monitor keeps the command held and the safety checks running.

Safety, the same for every backend. An angle outside ``[x_min − m, x_max + m]``
(``m = safety_margin_deg``), a pressure above ``u_max + pressure_margin_kpa``, a non-finite
or missing reading, a reply timeout, a device error or disconnect, a valve whose pressure has
not followed the command for more than ``stuck_steps`` periods (by ``stuck_tolerance_kpa``),
a board that applies another pressure than the one commanded (its echo of ``SET``, more than
``applied_tolerance_kpa`` off), an exception or Ctrl-C: vent (0 kPa) at once, then raise
:class:`~pmoloc.errors.PlantFault` with one line naming the value, the limit and the port. The
fault latches until ``reset()``. ``close()`` always vents first, never raises, and is
idempotent.

Every vent is verified. A board's ``OK 0`` says it received ``VENT``, not that the actuator is
empty: after every vent (a fault, ``close()`` at the end of a run or on a signal, the ``atexit``
hook, ``reset()``'s settling) the plant reads the pressure feedback back, every
:data:`VERIFY_POLL_S` s, until it is at most ``safe_pressure_kpa``, for at most
``vent_timeout_s``. If it never is (a valve that acknowledges and holds, an exhaust blocked, a
sensor gone), :attr:`HardwarePlant.danger` latches a message starting ``DANGER:``, printed once
on stderr; the loop then fails the run with it (:func:`pmoloc.loop.run_closed_loop`), the runner
tags it (``danger``) and ``run.py`` exits non-zero. An ``atexit`` vent can only print it: an
exit hook cannot change the exit status without skipping the hooks after it. With ``nidaqmx``
the read-back is the ITV's pressure monitor (an analog output of the valve's own sensor); the
echo of ``SET`` there is the pressure of the voltage actually written after the AO range's
clipping, so it catches a command beyond the USB-6009's 0-5 V but not a valve that ignores its
input -- that is what the monitor, the stuck check and the vent read-back see.

Every way out vents. A fault or an exception inside ``step`` vents at once; Ctrl-C too, and
the loop's ``finally`` calls ``close()``, whose vent a second Ctrl-C or SIGTERM cannot cut
short (:func:`pmoloc.signals.shielded`: absorbed, one line, the vent finishes). SIGTERM,
SIGHUP (an SSH drop), SIGQUIT and every other catchable termination signal end a run as
Ctrl-C does once ``run.py`` has called :func:`pmoloc.signals.install`. An interpreter exit
without ``close()`` (an uncaught exception elsewhere, ``sys.exit`` in a script) still vents:
the first ``reset()`` registers an ``atexit`` hook, ``close()`` removes it.

What SIGKILL (and a crash, or a stopped process) leaves to the rig's own watchdog is in
docs/plants.md.
"""

from __future__ import annotations

import atexit
import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, NoReturn, TypeVar

import numpy as np

from pmoloc import signals
from pmoloc.errors import PlantFault
from pmoloc.plants.rig_config import MIN_DT_S, HardwareOptions, RigBackend, rig_from_config

__all__ = [  # the options and the device interface are defined in pmoloc.plants.rig_config
    "MIN_DT_S",
    "VERIFY_POLL_S",
    "HardwareOptions",
    "HardwarePlant",
    "RigBackend",
    "build_hardware",
]

log = logging.getLogger(__name__)
T = TypeVar("T")
VERIFY_POLL_S = 0.05  #: how often a vent's read-back samples the pressure, s


class HardwarePlant:
    """A rig driven in real time; implements :class:`pmoloc.types.Plant`.

    The backend is opened by the first ``reset()`` (building the plant touches no device).

    Args:
        backend: the device (:class:`RigBackend`).
        u_min, u_max: command bounds, kPa (the actuator's).
        x_min, x_max: angle bounds, deg (the actuator's); safety limits add the margin.
        options: schedule and safety options.
        name: plant name (default ``"hardware:<backend name>"``).
    """

    def __init__(
        self,
        backend: RigBackend,
        *,
        u_min: float,
        u_max: float,
        x_min: float,
        x_max: float,
        options: HardwareOptions | None = None,
        name: str | None = None,
    ) -> None:
        self.backend, self.options = backend, options or HardwareOptions()
        self.dt = self.options.dt
        self.name = name or f"hardware:{backend.name}"
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.x_min, self.x_max = float(x_min), float(x_max)
        self._cmd_lo, self._cmd_hi = math.ceil(self.u_min), math.floor(self.u_max)
        m = self.options.safety_margin_deg
        self.angle_limits = (self.x_min - m, self.x_max + m)
        self.pressure_limit = self.u_max + self.options.pressure_margin_kpa
        self.fault: str | None = None  #: the latched fault message, cleared by ``reset()``
        self.vent_error: str | None = None  #: why the last vent failed, if it did
        #: ``"DANGER: ..."`` once a vent could not be verified (latched: the run must say so)
        self.danger: str | None = None
        self.last_vent_kpa = math.nan  #: the pressure the last vent's read-back saw, kPa
        self.last_applied = math.nan  #: the pressure the rig said it applied at the last SET
        self.last_tick = math.nan  #: ``time.monotonic()`` of the last step's sensor tick
        self.last_late_ms = 0.0  #: how late the last step was called after its tick, ms
        self._lock = threading.RLock()  # one backend transaction at a time
        self._opened = self._busy = False
        self._t0, self._k, self._last_exit, self._stuck = 0.0, 0, 0.0, 0
        self._held = 0.0  # the command the valve holds (0 after a vent), re-sent while idle
        self._jitter: list[float] = []
        self._misses = self._late = 0
        self._max_late = 0.0
        self._stop = threading.Event()
        self._monitor: threading.Thread | None = None

    @property
    def u_bounds(self) -> tuple[float, float]:
        """The command range ``(u_min, u_max)``, kPa."""
        return self.u_min, self.u_max

    def __enter__(self) -> HardwarePlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ Plant
    def reset(self) -> np.ndarray:
        """Open the rig if needed, vent, wait ``settle_s`` and return the measured state."""
        self.fault = None
        if not self._opened:
            self._call("open", self.backend.open, vent=False)
            self._opened, self._last_exit = True, time.monotonic()
            atexit.register(self._vent_at_exit)
        self._start_monitor()
        self._busy, self._held, self.last_applied = True, 0.0, math.nan
        try:
            self._call("VENT", self.backend.vent)
            time.sleep(self.options.settle_s)
            x = self._read()
            if not x[1] <= self.options.safe_pressure_kpa:  # still pressurised: wait, re-read
                danger = self._verify_vent()
                if danger:
                    self._fault(danger, vent=False)
                x = self._read()
        finally:
            self._busy, self._last_exit = False, time.monotonic()
        self._t0, self._k, self._stuck, self.last_late_ms = time.monotonic(), 0, 0, 0.0
        return x

    def step(self, u: float) -> np.ndarray:
        """Hold ``u`` kPa for one period; return ``[angle_deg, pressure_kPa]`` at the tick.

        Raises:
            PlantFault: after venting, on any fault (see the module docstring).
        """
        if self.fault is not None:
            raise PlantFault(self.fault)
        if not self._opened:
            raise PlantFault(f"{self.name}: step() before reset(): the rig is not open")
        try:
            u = float(u)
        except (TypeError, ValueError):
            u = math.nan
        if not math.isfinite(u):
            self._fault(f"{self.name}: command u={u!r} kPa is not a finite number")
        cmd = float(min(max(math.floor(u + 0.5), self._cmd_lo), self._cmd_hi))
        self._busy = True
        try:
            now, dt = time.monotonic(), self.dt
            deadline = self._t0 + (self._k + 1) * dt
            self.last_late_ms = 0.0
            if now > deadline:  # called after its tick: count the missed periods, re-anchor
                late = now - deadline
                missed = int(late // dt) + 1
                self._misses, self._late = self._misses + missed, self._late + 1
                self._max_late = max(self._max_late, late)
                self.last_late_ms = 1e3 * late
                msg = "%s: step %d late by %.1f ms: %d deadline(s) missed"
                log.warning(msg, self.name, len(self._jitter) + 1, 1e3 * late, missed)
                self._t0, self._k, deadline = now, 0, now + dt
            applied = self._call("SET", self.backend.set_pressure, cmd)
            self._held = cmd
            self._check_applied(cmd, applied)
            remaining = deadline - time.monotonic()
            if remaining > 0:
                time.sleep(remaining)
            self.last_tick = time.monotonic()
            self._k += 1
            x = self._read()
            self._check_valve(cmd, float(applied), float(x[1]))
            self._jitter.append(self.last_tick - deadline)  # a step that returned a sample
        finally:
            self._busy, self._last_exit = False, time.monotonic()
        return x

    def close(self) -> None:
        """Vent, then release the rig. Idempotent; never raises (failures are logged).

        SIGINT and the termination signals are absorbed until the rig is vented and released
        (one line each on stderr); the caller's shield, if any, records them too.
        """
        with signals.shielded("venting the rig"):
            self._stop.set()
            if self._monitor is not None:
                self._monitor.join(timeout=5.0)
                self._monitor = None
            if not self._opened:
                return
            self._opened = False
            atexit.unregister(self._vent_at_exit)
            err = self._vent_quietly()
            if err and not err.startswith("DANGER:"):  # a danger has been printed already
                log.error("%s: VENT FAILED on close (%s): check the rig", self.name, err)
            try:
                with self._lock:
                    self.backend.close()
            except Exception as exc:
                log.error("%s: closing the device failed: %s", self.name, exc)

    def _vent_at_exit(self) -> None:
        """The ``atexit`` hook: the interpreter exits with the rig open -- vent and close it."""
        if self._opened:
            log.warning("%s: exiting without close(): venting the rig", self.name)
            self.close()

    def timing_stats(self) -> dict[str, float | int]:
        """Jitter of the ticks (actual − ideal; ms: p50, p99, max) and deadline misses.

        Returns:
            ``steps`` (the steps that returned a sample: as many as the loop recorded);
            ``jitter_p50_ms``, ``jitter_p99_ms``, ``jitter_max_ms`` (NaN before
            the first step); ``deadline_misses`` (missed periods); ``late_steps`` (steps
            called after their tick); ``max_late_ms`` (the latest of them).
        """
        j = 1e3 * np.asarray(self._jitter, dtype=float)
        p50, p99, mx = np.percentile(j, [50, 99, 100]).tolist() if j.size else [math.nan] * 3
        return dict(
            steps=int(j.size),
            jitter_p50_ms=p50,
            jitter_p99_ms=p99,
            jitter_max_ms=mx,
            deadline_misses=self._misses,
            late_steps=self._late,
            max_late_ms=1e3 * self._max_late,
        )

    # ------------------------------------------------------------------ safety
    def _call(self, what: str, fn: Callable[..., T], *args: Any, vent: bool = True) -> T:
        """One backend transaction; any failure vents (if ``vent``) and raises PlantFault."""
        try:
            with self._lock:
                return fn(*args)
        except PlantFault as exc:
            self._fault(str(exc), exc, vent=vent)
        except Exception as exc:
            self._fault(
                f"{self.backend.name}: {what} failed: {type(exc).__name__}: {exc}", exc, vent=vent
            )
        except BaseException:  # Ctrl-C, SystemExit: vent, then let it through
            if vent:
                self._vent_quietly()
            raise

    def _read(self) -> np.ndarray:
        pressure, angle = self._call("READ", self.backend.read)
        lo, hi = self.angle_limits
        if not (math.isfinite(angle) and math.isfinite(pressure)):
            self._fault(f"{self.name}: invalid reading: angle {angle} deg, pressure {pressure} kPa")
        if not lo <= angle <= hi:
            self._fault(
                f"{self.name}: angle {angle:.1f} deg beyond the safety limits [{lo:g}, {hi:g}] deg "
                f"([x_min, x_max] = [{self.x_min:g}, {self.x_max:g}] ± safety_margin_deg)"
            )
        if pressure > self.pressure_limit:
            self._fault(
                f"{self.name}: pressure {pressure:.1f} kPa above the safety limit "
                f"{self.pressure_limit:g} kPa (u_max + pressure_margin_kpa)"
            )
        return np.array([float(angle), float(pressure)])

    def _check_applied(self, cmd: float, applied: Any) -> None:
        """The board's echo of ``SET`` must be the command (within ``applied_tolerance_kpa``)."""
        if not (isinstance(applied, (int, float)) and math.isfinite(applied)):
            self._fault(f"{self.name}: SET {cmd:g} kPa acknowledged with {applied!r}")
        self.last_applied = float(applied)
        tol = self.options.applied_tolerance_kpa
        if abs(applied - cmd) > tol:
            self._fault(
                f"{self.name}: SET {cmd:g} kPa but the rig applied {applied:g} kPa (more than "
                f"plant.applied_tolerance_kpa={tol:g} kPa off)"
            )

    def _check_valve(self, cmd: float, applied: float, pressure: float) -> None:
        o = self.options
        if o.stuck_steps <= 0:
            return
        self._stuck = self._stuck + 1 if abs(pressure - applied) > o.stuck_tolerance_kpa else 0
        if self._stuck > o.stuck_steps:
            self._fault(
                f"{self.name}: valve stuck: pressure feedback {pressure:.1f} kPa has not followed "
                f"the command {cmd:g} kPa (applied {applied:g}) for {self._stuck} periods "
                f"(> stuck_steps={o.stuck_steps}, tolerance {o.stuck_tolerance_kpa:g} kPa)"
            )

    def _fault(
        self, message: str, cause: BaseException | None = None, vent: bool = True
    ) -> NoReturn:
        """Vent at once, latch and raise the fault (one line)."""
        if vent:
            err = self._vent_quietly()
            if err.startswith("DANGER:"):
                message += f"; {err}"
            elif err:
                message += f"; VENT FAILED ({err}): the actuator may still be pressurised, check "
                message += "the rig"
            else:
                message += f"; vented to 0 kPa (read back {self.last_vent_kpa:.1f} kPa)"
        self.fault = message
        log.error(message)
        raise PlantFault(message) from cause

    def _vent_quietly(self) -> str:
        """Vent and verify it; return ``""``, why the vent failed, or the ``DANGER:`` message
        of a vent that did not empty the actuator (never raises an Exception; a signal waits
        until the read-back is done)."""
        self._held = 0.0
        with signals.shielded("venting the rig"):
            try:
                with self._lock:
                    self.backend.vent()
                self.vent_error = None
            except Exception as exc:
                self.vent_error = (
                    str(exc) if isinstance(exc, PlantFault) else f"{type(exc).__name__}: {exc}"
                )
                return self.vent_error
            return self._verify_vent()

    def _verify_vent(self) -> str:
        """Read the pressure back until it is at most ``safe_pressure_kpa`` (at most
        ``vent_timeout_s``); ``""``, or the ``DANGER:`` message (latched in :attr:`danger`,
        printed once on stderr)."""
        o, why = self.options, ""
        deadline = time.monotonic() + o.vent_timeout_s
        while True:
            try:
                with self._lock:
                    pressure = float(self.backend.read()[0])
                self.last_vent_kpa, why = pressure, f"it reads {pressure:.1f} kPa"
                if pressure <= o.safe_pressure_kpa:  # NaN is not
                    return ""
            except Exception as exc:  # no read-back is no verification
                text = str(exc) if isinstance(exc, PlantFault) else f"{type(exc).__name__}: {exc}"
                why = f"the pressure cannot be read back ({text})"
            if time.monotonic() >= deadline:
                break
            time.sleep(VERIFY_POLL_S)
        danger = (
            f"DANGER: {self.name}: the vent is not verified: {why} {o.vent_timeout_s:g} s after "
            f"VENT (plant.safe_pressure_kpa={o.safe_pressure_kpa:g}): the actuator may still "
            f"be pressurised, vent it by hand"
        )
        if self.danger is None:
            self.danger = danger
            try:
                print(danger, file=sys.stderr, flush=True)
            except (OSError, ValueError):  # no console left: the run's reason still says it
                pass
        return danger

    # ------------------------------------------------------------------ idle monitor
    def _start_monitor(self) -> None:
        if not self.options.watch_idle or (self._monitor and self._monitor.is_alive()):
            return
        self._stop.clear()
        self._monitor = threading.Thread(target=self._watch, name=f"{self.name}-idle", daemon=True)
        self._monitor.start()

    def _watch(self) -> None:
        """While the caller is away (> 1.5 dt since the last step): every dt, re-send the held
        command (a board watchdog sees it refreshed), then sample and check."""
        dt = self.dt
        while not self._stop.wait(dt):
            if self._busy or self.fault is not None or not self._opened:
                continue
            if time.monotonic() - self._last_exit < 1.5 * dt:
                continue
            try:
                with self._lock:
                    if self._busy or self._stop.is_set() or self.fault is not None:
                        continue
                    if self._held > 0:
                        applied = self._call("SET", self.backend.set_pressure, self._held)
                        self._check_applied(self._held, applied)
                    self._read()
            except PlantFault as exc:  # vented already; the next step() raises it
                self.fault = f"while idle between steps: {exc}"


def build_hardware(section: Mapping[str, Any], actuator: Any) -> HardwarePlant:
    """Build ``plant=hardware`` from its config section (see ``conf/plant/hardware.yaml``).

    No device is touched: the rig is opened by the plant's first ``reset()``.

    Args:
        section: the ``plant`` section (``name``, ``backend``, ``port``, ...).
        actuator: has ``u_min``, ``u_max``, ``x_min``, ``x_max`` (``pmoloc.config.build.Actuator``).

    Raises:
        ConfigError: naming the key (see :func:`~pmoloc.plants.rig_config.rig_from_config`).
    """
    backend, options = rig_from_config(section)
    return HardwarePlant(
        backend,
        options=options,
        u_min=actuator.u_min,
        u_max=actuator.u_max,
        x_min=actuator.x_min,
        x_max=actuator.x_max,
    )
