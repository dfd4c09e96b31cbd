"""A rig without a rig: the simulator behind a pseudo-terminal, speaking the serial protocol.

The simulator and the protocol are described in docs/plants.md.

Run ``python -m pmoloc.plants.emulator --actuator A``; the first line of stdout is ``PTY
/dev/pts/N``, the port to give ``plant=hardware plant.port=/dev/pts/N``. The emulator answers
the line protocol of :mod:`pmoloc.plants.serial_rig` with :class:`~pmoloc.plants.sim.
SoftActuatorSim` physics advancing in real time: each request first simulates the wall time
elapsed since the previous one (times ``--speed``) in 5 ms steps, holding the last ``SET``.

Fault injection (``n`` counts requests, ``HELLO`` included):

==========================  =================================================================
flag                        effect
==========================  =================================================================
``--drop-every N``          every N-th request gets no reply (the client times out)
``--garbage-every N``       every N-th reply is a garbled, non-ASCII line
``--nan-after N``           ``READ`` reports a NaN angle after N requests (a dead flex sensor)
``--stuck-valve``           ``SET``/``VENT`` are acknowledged but the valve does not move
``--lie-vent``              ``VENT`` is answered ``OK 0`` but the valve keeps its pressure
``--apply-fraction F``      the valve applies F times each command, and says so (``SET 14`` ->
                            ``OK 7`` for F = 0.5)
``--disconnect-after N``    after answering N requests, close the pty master and exit
``--version V``             announce protocol version V in the ``HELLO`` reply
``--no-watchdog``           answer ``WATCHDOG`` with ``ERR``, as firmware without the watchdog
==========================  =================================================================

The board watchdog (``WATCHDOG <ms>``, see :mod:`pmoloc.plants.serial_rig`) runs on wall-clock
time in the serving loop, checked at least every 50 ms: a command above 0 kPa not refreshed by a
``SET`` within the period is vented, noted in ``events`` (and on stderr with ``-v``), and
reported to the next ``SET``/``READ`` as ``ERR watchdog: ...``.

In-process: ``emu = Emulator(ACTUATORS["A"]); port = emu.start(); ...; emu.stop()``
(:class:`Emulator` lists what it received and did). A bad argument is one line, exit status 2.
"""

from __future__ import annotations

import argparse
import math
import os
import select
import sys
import threading
import time
import tty
from pathlib import Path

from pmoloc.errors import ConfigError
from pmoloc.plants.serial_rig import PROTOCOL_VERSION
from pmoloc.plants.sim import ACTUATORS, ActuatorPhysics, SoftActuatorSim

SUBSTEP = 0.005  #: simulated time step, s
MAX_CATCH_UP = 2000  #: at most this many steps (10 s) are simulated per request; older is skipped
GARBAGE = b"#~\xff\xfeG@RB4GE\x07\n"
WATCHDOG_POLL = 0.05  #: the serving loop's longest wait, so the watchdog's resolution, s
MAX_YAML_BYTES = 1_000_000  #: an actuator yaml larger than this is not one


def load_physics(spec: str, unit: int | None = None) -> ActuatorPhysics:
    """Physics of actuator ``spec``: a name of :data:`~pmoloc.plants.sim.ACTUATORS` or the path
    of an actuator yaml (``conf/actuator/*.yaml``, its ``physics`` section); ``unit`` draws a
    fabrication unit.

    Raises:
        ConfigError: one line naming the key: not a name or a regular file, unreadable, not
            YAML, no ``physics`` section, a bad physics value.
    """
    if spec in ACTUATORS:
        physics = ACTUATORS[spec]
    else:
        physics = _physics_file(Path(spec))
    return physics if unit is None else physics.unit(unit)


def _physics_file(path: Path) -> ActuatorPhysics:
    import yaml

    if not path.is_file():
        what = "a directory" if path.is_dir() else "no such file" if not path.exists() else ""
        raise ConfigError(
            "actuator",
            f"expected one of {sorted(ACTUATORS)} or an actuator yaml file, got "
            f"{str(path)!r}" + (f" ({what})" if what else " (not a regular file)"),
        )
    try:
        if path.stat().st_size > MAX_YAML_BYTES:
            raise ConfigError(
                "actuator", f"{path}: larger than {MAX_YAML_BYTES} bytes: not an actuator yaml"
            )
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        why = " ".join(str(exc).split())  # one line
        raise ConfigError("actuator", f"{path}: cannot be read as YAML: {why}") from None
    section = doc.get("physics") if isinstance(doc, dict) else None
    if not isinstance(section, dict):
        raise ConfigError(
            "actuator.physics",
            f"{path} has no physics section (expected an actuator yaml like conf/actuator/A.yaml)",
        )
    try:
        return ActuatorPhysics(**section)
    except TypeError as exc:
        raise ConfigError("actuator.physics", f"{path}: {exc}") from None
    except ConfigError as exc:
        raise ConfigError(exc.key, f"{path}: {exc.message}") from None


class Emulator:
    """The serial rig emulator; see the module docstring for the protocol and the faults.

    Args:
        physics: the simulated actuator.
        name: the rig name in the ``HELLO`` reply.
        seed: sensor-noise seed.
        drop_every, garbage_every, nan_after, disconnect_after: fault injection (0 = off).
        stuck_valve: the valve ignores ``SET``, ``VENT`` and the watchdog's vent.
        lie_vent: ``VENT`` is acknowledged (``OK 0``) but not carried out.
        apply_fraction: the valve applies this fraction of every ``SET`` (rounded to 1 kPa)
            and answers the value applied.
        version: the protocol version announced.
        speed: simulated seconds per wall-clock second.
        watchdog: the device has the board watchdog (``False``: ``WATCHDOG`` is unknown).

    Attributes:
        received: every request line, in order.
        events: what the device did by itself (``"watchdog: no SET for 500 ms, vented"``).
        watchdog_ms: the watchdog's period, ms (0 = off; set by ``WATCHDOG``, reset by
            ``HELLO``).
        port: the slave's path once started.
    """

    def __init__(
        self,
        physics: ActuatorPhysics,
        *,
        name: str = "emulator",
        seed: int = 0,
        drop_every: int = 0,
        garbage_every: int = 0,
        nan_after: int = 0,
        stuck_valve: bool = False,
        disconnect_after: int = 0,
        version: int | str = PROTOCOL_VERSION,
        speed: float = 1.0,
        watchdog: bool = True,
        lie_vent: bool = False,
        apply_fraction: float = 1.0,
    ) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be > 0, got {speed}")
        if not (math.isfinite(apply_fraction) and 0 <= apply_fraction <= 1):
            raise ValueError(f"apply_fraction must be in [0, 1], got {apply_fraction}")
        self.lie_vent, self.apply_fraction = bool(lie_vent), float(apply_fraction)
        self.sim = SoftActuatorSim(physics, name=name, dt=SUBSTEP, substep=SUBSTEP, seed=seed)
        self.name, self.version, self.speed = name, version, float(speed)
        self.drop_every, self.garbage_every = int(drop_every), int(garbage_every)
        self.nan_after, self.disconnect_after = int(nan_after), int(disconnect_after)
        self.stuck_valve = bool(stuck_valve)
        self.received: list[str] = []
        self.events: list[str] = []
        self.has_watchdog, self.watchdog_ms = bool(watchdog), 0
        self._armed, self._set_at, self._tripped = False, 0.0, ""
        self.port: str | None = None
        self.disconnected = False
        self._cmd, self._meas = 0.0, self.sim.reset()
        self._t_wall, self._t_sim = time.monotonic(), 0.0
        self._master = self._slave = -1
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ protocol
    def handle(self, line: str) -> bytes | None:
        """Answer one request line (without its newline); ``None`` = no reply (dropped)."""
        self.received.append(line)
        n = len(self.received)
        self._advance()
        reply = (self._answer(line, n) + "\n").encode("ascii")
        if self.disconnect_after and n >= self.disconnect_after:
            self.disconnected = True
        if self.drop_every and n % self.drop_every == 0:
            return None
        if self.garbage_every and n % self.garbage_every == 0:
            return GARBAGE
        return reply

    def _answer(self, line: str, n: int) -> str:
        cmd, _, arg = line.strip().partition(" ")
        if cmd == "HELLO":  # a new session: watchdog off, nothing latched
            self.watchdog_ms, self._armed, self._tripped = 0, False, ""
            return f"RIG {self.version} {self.name}"
        if cmd in ("SET", "READ") and self._tripped:  # report the watchdog's vent, once
            why, self._tripped = self._tripped, ""
            return f"ERR watchdog: {why}"
        if cmd == "SET":
            try:
                kpa = float(arg)
            except ValueError:
                kpa = math.nan
            if not math.isfinite(kpa):
                return f"ERR SET expects a pressure in kPa, got {arg.strip()!r}"
            applied = min(max(math.floor(kpa + 0.5), 0.0), self.sim.physics.p_max)
            applied = float(math.floor(applied * self.apply_fraction + 0.5))
            if not self.stuck_valve:
                self._cmd = applied
            self._armed, self._set_at = applied > 0, time.monotonic()
            return f"OK {applied:g}"
        if cmd == "READ":
            angle, pressure = float(self._meas[0]), float(self._meas[1])
            if self.nan_after and n > self.nan_after:
                angle = math.nan
            return f"DATA {pressure:.2f} {angle:.2f}"
        if cmd == "VENT":
            if not (self.stuck_valve or self.lie_vent):
                self._cmd = 0.0
            self._armed = False
            return "OK 0"
        if cmd == "WATCHDOG" and self.has_watchdog:
            try:
                ms = int(arg)
            except ValueError:
                ms = -1
            if ms < 0:
                return f"ERR WATCHDOG expects a period in ms >= 0 (0 = off), got {arg.strip()!r}"
            self.watchdog_ms, self._set_at = ms, time.monotonic()  # counts from now
            return f"OK {ms}"
        return f"ERR unknown command {line.strip()!r}" if line.strip() else "ERR empty request"

    # ------------------------------------------------------------------ board watchdog
    @property
    def command(self) -> float:
        """The valve's command now, kPa (0 after ``VENT`` or the watchdog's vent)."""
        return self._cmd

    @property
    def watchdog_deadline(self) -> float | None:
        """The ``time.monotonic()`` at which the watchdog vents; ``None`` while it is off or
        has nothing to vent (no pressurising ``SET`` since the last vent)."""
        if not (self.watchdog_ms and self._armed):
            return None
        return self._set_at + self.watchdog_ms / 1e3

    def poll_watchdog(self, now: float | None = None) -> bool:
        """Vent if the watchdog's period has run out at ``now`` (default: the clock's now);
        True if it did. Called by the serving loop."""
        deadline = self.watchdog_deadline
        if deadline is None or (time.monotonic() if now is None else now) < deadline:
            return False
        self._advance()  # the valve held the command until now
        if not self.stuck_valve:
            self._cmd = 0.0
        self._armed = False
        self._tripped = f"no SET for {self.watchdog_ms} ms, vented"
        self.events.append(f"watchdog: {self._tripped}")
        return True

    def _advance(self) -> None:
        """Simulate the wall time elapsed since the last request (times ``speed``)."""
        target = (time.monotonic() - self._t_wall) * self.speed
        steps = int((target - self._t_sim) / SUBSTEP)
        if steps > MAX_CATCH_UP:  # idle for long: the actuator has settled anyway
            self._t_sim += (steps - MAX_CATCH_UP) * SUBSTEP
            steps = MAX_CATCH_UP
        for _ in range(steps):
            self._meas = self.sim.step(self._cmd)
        self._t_sim += steps * SUBSTEP

    # ------------------------------------------------------------------ pseudo-terminal
    def start(self) -> str:
        """Open the pty, start serving in a daemon thread; return the slave's path."""
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline: bytes pass unchanged
        self.port = os.ttyname(self._slave)
        self._t_wall, self._t_sim = time.monotonic(), 0.0
        self._thread = threading.Thread(target=self._serve, name="rig-emulator", daemon=True)
        self._thread.start()
        return self.port

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the emulator stops (disconnect or :meth:`stop`); True if it did."""
        if self._thread is not None:
            self._thread.join(timeout)
        return self._thread is None or not self._thread.is_alive()

    def stop(self) -> None:
        """Stop serving and close the pty (idempotent)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._close_fds()

    def _close_fds(self) -> None:
        for attr in ("_master", "_slave"):
            fd = getattr(self, attr)
            setattr(self, attr, -1)
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass

    def _serve(self) -> None:
        buf = b""
        try:
            while not self._stop.is_set():
                self.poll_watchdog()
                ready, _, _ = select.select([self._master], [], [], WATCHDOG_POLL)
                if not ready:
                    continue
                try:
                    data = os.read(self._master, 4096)
                except OSError:  # no client on the slave side right now
                    time.sleep(0.01)
                    continue
                buf += data
                while b"\n" in buf and not self.disconnected:
                    raw, buf = buf.split(b"\n", 1)
                    reply = self.handle(raw.decode("ascii", "replace").rstrip("\r"))
                    if reply is not None:
                        os.write(self._master, reply)
                if self.disconnected:
                    return
        finally:
            if self.disconnected:
                time.sleep(0.05)  # let the client take the last reply
                self._close_fds()  # its next read or write fails: a pulled cable


class _Parser(argparse.ArgumentParser):
    """argparse, but an error is one line (no usage block) and exit status 2."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _count(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return n


def _speed(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and 0 <= v <= 1):
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return v


def _token(text: str) -> str:
    if not text or text.split() != [text] or not text.isascii():
        raise argparse.ArgumentTypeError(f"expected one ASCII word, got {text!r}")
    return text


def main(argv: list[str] | None = None) -> int:
    p = _Parser(
        prog="python -m pmoloc.plants.emulator",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--actuator", required=True, help="A, B, C or an actuator yaml file")
    p.add_argument("--unit", type=_count, default=None, help="fabrication unit (default: nominal)")
    p.add_argument("--seed", type=_count, default=0, help="sensor-noise seed")
    p.add_argument("--drop-every", type=_count, default=0, metavar="N")
    p.add_argument("--garbage-every", type=_count, default=0, metavar="N")
    p.add_argument("--nan-after", type=_count, default=0, metavar="N")
    p.add_argument("--stuck-valve", action="store_true")
    p.add_argument("--lie-vent", action="store_true", help="acknowledge VENT, keep the pressure")
    p.add_argument(
        "--apply-fraction",
        type=_fraction,
        default=1.0,
        metavar="F",
        help="apply F times each command (and answer that)",
    )
    p.add_argument("--disconnect-after", type=_count, default=0, metavar="N")
    p.add_argument(
        "--version", type=_token, default=str(PROTOCOL_VERSION), help="protocol version announced"
    )
    p.add_argument("--no-watchdog", action="store_true", help="a rig without the watchdog")
    p.add_argument("--speed", type=_speed, default=1.0, help="simulated s per wall-clock s")
    p.add_argument("-v", "--verbose", action="store_true", help="echo requests to stderr")
    a = p.parse_args(argv)
    try:
        physics = load_physics(a.actuator, a.unit)
    except ConfigError as exc:
        key = "" if exc.key == "actuator" else f"{exc.key}: "
        p.error(f"argument --actuator: {key}{exc.message}")
    emu = Emulator(
        physics,
        name=f"emulator-{Path(a.actuator).stem}",
        seed=a.seed,
        drop_every=a.drop_every,
        garbage_every=a.garbage_every,
        nan_after=a.nan_after,
        stuck_valve=a.stuck_valve,
        lie_vent=a.lie_vent,
        apply_fraction=a.apply_fraction,
        disconnect_after=a.disconnect_after,
        version=a.version,
        speed=a.speed,
        watchdog=not a.no_watchdog,
    )
    try:
        port = emu.start()
    except OSError as exc:
        print(f"{p.prog}: error: cannot open a pseudo-terminal: {exc}", file=sys.stderr)
        return 1
    print(f"PTY {port}", flush=True)
    seen = events = 0
    try:
        while True:
            done = emu.wait(0.2)
            if a.verbose:
                for line in emu.received[seen:]:
                    print(f"< {line}", file=sys.stderr, flush=True)
                for event in emu.events[events:]:
                    print(f"! {event}", file=sys.stderr, flush=True)
                seen, events = len(emu.received), len(emu.events)
            if done:
                break
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    if emu.disconnected:
        print(f"disconnected after {len(emu.received)} requests", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
