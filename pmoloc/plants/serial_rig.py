"""Serial backend of ``plant=hardware`` (docs/plants.md): a microcontroller rig over pyserial.

The rig speaks an ASCII line protocol, ``\\n``-terminated (a trailing ``\\r`` is tolerated),
exactly one reply per request:

==================  ==================================  ==========================================
request             reply                               meaning
==================  ==================================  ==========================================
``HELLO``           ``RIG <protocol-version> <name>``   handshake; the version must be ``1``
``SET <kPa>``       ``OK <applied_kPa>``                hold this valve pressure (rig may clamp)
``READ``            ``DATA <pressure_kPa> <angle_deg>`` sample the pressure feedback and the flex
                                                        sensor now
``VENT``            ``OK 0``                            0 kPa at once
``WATCHDOG <ms>``   ``OK <ms>``                         the board watchdog: vent by itself when no
                                                        ``SET`` arrives for ``<ms>`` (0 = off)
anything wrong      ``ERR <message>``                   e.g. ``ERR unknown command 'FOO'``
==================  ==================================  ==========================================

The board watchdog (optional; a rig that lacks it answers ``ERR``) is what vents the rig when
nothing of the host runs any more: ``kill -9``, a crash, a suspended process, a pulled cable.
``HELLO`` starts a session with it off. ``WATCHDOG <ms>`` (an integer, ``0`` = off) arms it for
every later pressurising ``SET``: while the valve's command is above 0 kPa, if no ``SET``
arrives for ``<ms>`` milliseconds the board commands 0 kPa by itself and latches the event;
``VENT`` and ``SET 0`` disarm it (nothing to hold). The latched event is reported once, to the
next ``SET`` or ``READ``, which is answered ``ERR watchdog: <why>`` instead of being carried out
(a host that comes back learns that the rig vented under it); ``VENT`` is carried out as usual.
:class:`SerialRig` sends ``WATCHDOG <watchdog_ms>`` after the handshake when
``plant.watchdog_ms`` > 0, and :class:`~pmoloc.plants.hardware.HardwarePlant` re-sends the held
command while the loop is away between steps, so the watchdog trips only when the host is gone
or stopped (with ``watch_idle: false``, a pause between steps longer than the period vents the
rig and fails the run). Choose the period above the longest request round trip plus 2.5
control periods; ``plant=hardware`` refuses less than 5 periods.

Every reply has a timeout (``timeout_s``) and a length (:data:`MAX_REPLY_BYTES`: the longest
valid reply is some 40 bytes); stale input is flushed before each request, so a reply that
arrives late cannot be taken for the answer to the next request. What a board sends is quoted in
messages, the console and MLflow tags cut to :data:`QUOTE_CHARS` characters (a board streaming
noise gives one short line, not kilobytes). The port is checked when the plant is built,
before anything is logged (:func:`check_port`): a missing device, a regular file or a device
that is not a terminal (``/dev/zero``) is one line naming ``plant.port``. Failures raise
:class:`~pmoloc.errors.PlantFault` (:class:`RigTimeout`, :class:`RigError` and its
:class:`RigWatchdog`, :class:`RigGarbage`, :class:`RigDisconnected`) whose message names the
port, the request and what came back; :class:`~pmoloc.plants.hardware.HardwarePlant` turns them
into a vent and a failed run.

Firmware sketch (Arduino): ``Serial.begin(115200)``; read a line; ``HELLO`` ->
``Serial.println("RIG 1 my-rig")``; ``SET`` -> write the valve DAC, reply the value written;
``READ`` -> ``analogRead`` both sensors, convert to kPa and degrees, reply; ``VENT`` -> DAC 0;
``WATCHDOG`` -> store the period, reply it; in ``loop()``, ``if (period && dac > 0 && millis() -
last_set > period) { dac = 0; tripped = true; }``.
"""

from __future__ import annotations

import contextlib
import math
import os
import stat
import time
from collections import deque
from collections.abc import Mapping
from typing import Any

from pmoloc.errors import ConfigError, PlantFault

try:  # pyserial's POSIX port flushes with termios, whose error is not an OSError
    from termios import error as _TermiosError
except ImportError:  # Windows
    _TermiosError = OSError

PROTOCOL_VERSION = 1  #: the version of the line protocol above that this module speaks
#: its keys in ``plant=hardware``
CONFIG_KEYS = ("port", "baudrate", "timeout_s", "boot_s", "watchdog_ms")
MAX_REPLY_BYTES = 256  #: a reply line longer than this is garbage (the valid ones are ~40 bytes)
QUOTE_CHARS = 80  #: at most this much of what a board sent is quoted in a message


def quote(raw: bytes | str, bare: bool = False) -> str:
    """``repr`` of what a board sent (``bare``: the text itself), cut to :data:`QUOTE_CHARS`
    characters (then with its length)."""
    text = raw if bare and isinstance(raw, str) else repr(raw)
    if len(text) <= QUOTE_CHARS:
        return text
    return f"{text[:QUOTE_CHARS]}... ({len(raw)} {'bytes' if isinstance(raw, bytes) else 'chars'})"


def check_port(port: str, key: str = "plant.port") -> None:
    """Refuse a port that cannot be a rig, before anything runs: a path that does not exist,
    is not a character device (a regular file, a directory) or is one but not a terminal
    (``/dev/zero``, ``/dev/null``). URLs (``socket://``, ``rfc2217://``) and Windows names
    (``COM3``) are left to pyserial.

    Raises:
        ConfigError: naming ``key``.
    """
    if "://" in port or not port.startswith("/"):
        return
    try:
        mode = os.stat(port).st_mode
    except FileNotFoundError:
        why = f"no such device {port!r} (is the rig plugged in? ls /dev/tty*)"
        raise ConfigError(key, why) from None
    except OSError as exc:
        raise ConfigError(key, f"{port!r}: {exc.strerror or exc}") from None
    if not stat.S_ISCHR(mode):
        what = "a directory" if stat.S_ISDIR(mode) else "a regular file"
        what = what if stat.S_ISDIR(mode) or stat.S_ISREG(mode) else "not a device"
        raise ConfigError(key, f"{port!r} is {what}, not a serial port")
    try:  # a terminal? open without becoming its controlling one, without waiting for carrier
        fd = os.open(port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError as exc:
        raise ConfigError(key, f"{port!r} cannot be opened: {exc.strerror or exc}") from None
    try:
        if not os.isatty(fd):
            raise ConfigError(key, f"{port!r} is a device but not a serial port (not a terminal)")
    finally:
        os.close(fd)


class RigTimeout(PlantFault):
    """No complete reply line within the timeout."""


class RigError(PlantFault):
    """The rig answered ``ERR <message>``."""


class RigGarbage(PlantFault):
    """The reply was not the expected keyword and fields (garbage, another reply)."""


class RigDisconnected(PlantFault):
    """The port failed: the device was unplugged or its end of the line closed."""


class RigWatchdog(RigError):
    """The rig's board watchdog vented it (``ERR watchdog: ...``): no ``SET`` for too long."""


class SerialRig:
    """A rig on a serial port (or any pyserial URL, e.g. ``socket://host:port``).

    Implements :class:`pmoloc.plants.rig_config.RigBackend`.

    Args:
        port: device path (``/dev/ttyACM0``, ``COM3``, an emulator's ``/dev/pts/N``) or URL.
        baudrate: line speed (ignored by pseudo-terminals).
        timeout_s: the longest wait for one reply, s.
        boot_s: how long the handshake keeps retrying ``HELLO`` after opening (many boards
            reset when the port opens and need ~2 s to boot), s.
        watchdog_ms: the board watchdog's period, sent as ``WATCHDOG <ms>`` after the
            handshake, ms; 0 (the default) sends nothing and leaves it off.

    Attributes:
        name: ``"serial <port>"``, used in every message.
        rig_name: the name the rig gave in its ``HELLO`` reply.
        history: the last 64 lines sent (``"> ..."``) and received (``"< ..."``), for reports.
    """

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = 115200,
        timeout_s: float = 0.5,
        boot_s: float = 2.0,
        watchdog_ms: int = 0,
    ) -> None:
        self.port, self.baudrate = str(port), int(baudrate)
        self.timeout_s, self.boot_s = float(timeout_s), float(boot_s)
        self.watchdog_ms = int(watchdog_ms)
        self.name = f"serial {self.port}"
        self.rig_name = ""
        self.history: deque[str] = deque(maxlen=64)
        self._ser: Any = None
        self._serial: Any = None  # the pyserial module, imported by open()

    @classmethod
    def from_config(cls, section: Mapping[str, Any], prefix: str = "plant") -> SerialRig:
        """From ``{port, baudrate, timeout_s, boot_s, watchdog_ms}``; a bad value is a
        ConfigError naming its key."""
        port = section.get("port")
        if not isinstance(port, str) or not port:
            raise ConfigError(
                f"{prefix}.port",
                "plant=hardware with backend=serial needs the rig's serial "
                f"port, e.g. {prefix}.port=/dev/ttyACM0 (got {port!r})",
            )
        kwargs = {k: section[k] for k in CONFIG_KEYS[1:] if section.get(k) is not None}
        for key, v in kwargs.items():
            number = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
            if key == "watchdog_ms":
                if not (number and v >= 0 and v == int(v)):
                    raise ConfigError(
                        f"{prefix}.{key}", f"expected an integer >= 0 (ms; 0 = off), got {v!r}"
                    )
            elif not (number and v > 0):
                raise ConfigError(f"{prefix}.{key}", f"expected a number > 0, got {v!r}")
        if kwargs.get("baudrate", 1) != int(kwargs.get("baudrate", 1)):
            raise ConfigError(
                f"{prefix}.baudrate", f"expected an integer, got {kwargs['baudrate']}"
            )
        check_port(port, f"{prefix}.port")
        return cls(port, **kwargs)

    # ------------------------------------------------------------------ RigBackend
    def open(self) -> None:
        """Open the port and check the rig's protocol version (``HELLO``)."""
        try:
            import serial
        except ImportError:
            raise PlantFault(
                f"{self.name}: the serial backend needs pyserial: pip install pyserial"
            ) from None
        self._serial = serial
        try:
            self._ser = serial.serial_for_url(
                self.port,
                baudrate=self.baudrate,
                timeout=self.timeout_s,
                write_timeout=self.timeout_s,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise PlantFault(f"{self.name}: cannot open the port: {exc}") from None
        self._handshake()
        if self.watchdog_ms:
            self._arm_watchdog()

    def set_pressure(self, kpa: float) -> float:
        """Send ``SET <kPa>``; return the pressure the rig applied, kPa."""
        request = f"SET {kpa:g}"
        return self._numbers(request, self.request(request, "OK"), 1)[0]

    def read(self) -> tuple[float, float]:
        """Send ``READ``; return ``(pressure_kPa, angle_deg)`` (NaN passes through as NaN)."""
        pressure, angle = self._numbers("READ", self.request("READ", "DATA"), 2)
        return pressure, angle

    def vent(self) -> None:
        """Send ``VENT`` (one retry on a timeout or a garbled reply); expect ``OK 0``."""
        try:
            rest = self.request("VENT", "OK")
        except (RigTimeout, RigGarbage):
            rest = self.request("VENT", "OK")
        if self._numbers("VENT", rest, 1)[0] != 0.0:
            raise PlantFault(f"{self.name}: VENT acknowledged with {quote(rest)}, expected 'OK 0'")

    def close(self) -> None:
        """Close the port (idempotent; does not vent: the plant does that first)."""
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except Exception:  # a vanished device cannot be closed cleanly; nothing to do
                pass

    # ------------------------------------------------------------------ protocol
    def request(self, line: str, expect: str) -> str:
        """Send one request line and return its reply after the ``expect`` keyword.

        Raises:
            RigTimeout: no complete reply line within ``timeout_s``.
            RigError: the rig replied ``ERR <message>``.
            RigGarbage: the reply was garbage or another keyword; the message quotes it.
            RigDisconnected: the port failed (device unplugged, emulator gone).
        """
        ser = self._ser
        if ser is None:
            raise PlantFault(f"{self.name}: port is not open (request {line!r})")
        serial = self._serial
        try:
            self.history.append(f"> {line}")
            ser.reset_input_buffer()  # a late reply to an earlier request is not ours
            ser.write(line.encode("ascii") + b"\n")
            raw = ser.read_until(b"\n", MAX_REPLY_BYTES)
        except serial.SerialTimeoutException:
            raise RigTimeout(
                f"{self.name}: could not send {line!r} within {self.timeout_s:g} s"
            ) from None
        except (serial.SerialException, OSError, _TermiosError, TypeError) as exc:
            # pyserial raises TypeError when the fd vanished under it during a read
            raise RigDisconnected(
                f"{self.name}: device disconnected or port failed during {line!r}: {exc}"
            ) from None
        if raw:
            self.history.append(f"< {quote(raw)}")
        if len(raw) >= MAX_REPLY_BYTES and not raw.endswith(b"\n"):
            with contextlib.suppress(Exception):  # the rest of the noise is not a reply either
                ser.reset_input_buffer()
            raise RigGarbage(
                f"{self.name}: garbage reply to {line!r}: more than {MAX_REPLY_BYTES} bytes "
                f"without a newline: {quote(raw)}"
            )
        if not raw.endswith(b"\n"):
            got = f" (got only {quote(raw)})" if raw else ""
            raise RigTimeout(f"{self.name}: no reply to {line!r} within {self.timeout_s:g} s{got}")
        try:
            text = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise RigGarbage(f"{self.name}: garbage reply to {line!r}: {quote(raw)}") from None
        head, _, rest = text.partition(" ")
        if head == "ERR" and rest.startswith("watchdog"):
            raise RigWatchdog(
                f"{self.name}: rig error on {line!r}: {quote(rest.strip(), bare=True)} -- the "
                f"board watchdog vented the rig: no SET reached it for "
                f"plant.watchdog_ms={self.watchdog_ms} ms (this process was stopped or stalled)"
            )
        if head == "ERR":
            why = quote(rest.strip(), bare=True) if rest.strip() else "(no message)"
            raise RigError(f"{self.name}: rig error on {line!r}: {why}")
        if head != expect:
            raise RigGarbage(
                f"{self.name}: unexpected reply to {line!r}: {quote(text)} "
                f"(expected '{expect} ...')"
            )
        return rest.strip()

    def _numbers(self, request: str, rest: str, n: int) -> list[float]:
        parts = rest.split()
        try:
            if len(parts) != n:
                raise ValueError
            return [float(p) for p in parts]
        except ValueError:
            raise RigGarbage(
                f"{self.name}: unexpected reply to {request!r}: {quote(rest)} (expected {n} "
                "number(s))"
            ) from None

    def _handshake(self) -> None:
        deadline = time.monotonic() + self.boot_s
        while True:
            try:
                rest = self.request("HELLO", "RIG")
                break
            except PlantFault as exc:
                if isinstance(exc, RigDisconnected) or time.monotonic() >= deadline:
                    self.close()
                    raise PlantFault(
                        f"{exc} -- no valid HELLO reply within boot_s={self.boot_s:g} s: is the "
                        f"rig's firmware running and speaking the pmoloc protocol at "
                        f"{self.baudrate} baud?"
                    ) from None
        version, _, name = rest.partition(" ")
        if version != str(PROTOCOL_VERSION):
            self.close()
            raise PlantFault(
                f"{self.name}: protocol version mismatch: the rig speaks version {quote(version)}, "
                f"pmoloc speaks version {PROTOCOL_VERSION}; update the rig's firmware or pmoloc"
            )
        self.rig_name = name.strip()[:64]  # a name, not whatever the board streams

    def _arm_watchdog(self) -> None:
        request = f"WATCHDOG {self.watchdog_ms}"
        try:
            applied = self._numbers(request, self.request(request, "OK"), 1)[0]
        except RigError as exc:
            self.close()
            raise PlantFault(
                f"{exc} -- this rig has no board watchdog: set plant.watchdog_ms=0, or update its "
                f"firmware (the WATCHDOG request of the pmoloc protocol)"
            ) from None
        except PlantFault:
            self.close()
            raise
        if applied != self.watchdog_ms:
            self.close()
            raise PlantFault(
                f"{self.name}: the rig set its watchdog to {applied:g} ms, not "
                f"plant.watchdog_ms={self.watchdog_ms}: choose a period the rig supports"
            )
