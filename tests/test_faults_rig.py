"""Faults, the rig side: every way a rig run can end vents the rig, nothing is lost.

Real signals to a real ``python run.py plant=hardware`` on the pseudo-terminal emulator (SIGHUP,
SIGQUIT, SIGTERM, SIGINT, a second SIGINT during the vent), ``kill -9`` and SIGSTOP with and
without the board watchdog, an interpreter exit without ``close()``, the emulator's arguments,
and :mod:`pmoloc.signals` itself. Behaviour only: no test asserts a duration.
"""

from __future__ import annotations

import contextlib
import io
import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from test_hardware import (  # noqa: F401  (pty_port: a fixture)
    ROOT,
    FakeRig,
    bare_plant,
    default_signals,
    mlflow_run,
    pty_port,
    vented_last,
)
from test_hardware import run_py_on_emulator as run_py

from pmoloc import signals
from pmoloc.errors import ConfigError, PlantFault
from pmoloc.plants import hardware
from pmoloc.plants.emulator import Emulator
from pmoloc.plants.hardware import build_hardware
from pmoloc.plants.rig_config import HardwareOptions
from pmoloc.plants.serial_rig import RigWatchdog, SerialRig
from pmoloc.plants.sim import ACTUATORS

ALL = (signal.SIGINT, *signals.TERMINATING)


@pytest.fixture
def handlers():
    """Put every handler :mod:`pmoloc.signals` may change back as it was (the
    unraisable-exception hook: conftest's ``_signal_handlers_restored``)."""
    saved = {s: signal.getsignal(s) for s in ALL}
    yield
    for s, h in saved.items():
        if h is not None:
            signal.signal(s, h)


def no_shield_is_active() -> bool:
    """Whether no :func:`signals.shielded` block is active: with :func:`signals.install`'s
    handlers a SIGTERM is then Ctrl-C, where inside a shield it would be absorbed."""
    signals.install()
    try:
        signal.raise_signal(signal.SIGTERM)
    except KeyboardInterrupt:
        return True
    return False


def wait_for(condition: Callable[[], object], timeout: float = 30.0) -> bool:
    """Poll ``condition`` until it holds (True) or ``timeout`` s pass (False)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


# ---------------------------------------------------------------- pmoloc.signals
def test_a_shield_absorbs_and_records_what_arrives(handlers, capsys) -> None:
    with signals.shielded("saving the results") as shield:
        signal.raise_signal(signal.SIGINT)  # Ctrl-C
        signal.raise_signal(signal.SIGTERM)
        signal.raise_signal(signal.SIGHUP)
        done = True  # the block ran to its end
    assert done and shield.received == ["SIGINT", "SIGTERM", "SIGHUP"]
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "SIGINT received while saving the results: finishing that first"
    assert len(err) == 3


def test_a_shield_puts_the_handlers_back(handlers) -> None:
    signal.signal(signal.SIGUSR1, signal.SIG_IGN)
    before = {s: signal.getsignal(s) for s in ALL}
    with signals.shielded():
        assert signal.getsignal(signal.SIGINT) is not before[signal.SIGINT]
    assert {s: signal.getsignal(s) for s in ALL} == before
    with pytest.raises(KeyboardInterrupt):  # Ctrl-C is Ctrl-C again
        signal.raise_signal(signal.SIGINT)


def test_nested_shields_all_see_what_the_inner_one_absorbed(handlers, capsys) -> None:
    with signals.shielded("saving") as outer:
        with signals.shielded("venting the rig") as inner:
            signal.raise_signal(signal.SIGINT)
        signal.raise_signal(signal.SIGTERM)
    assert inner.received == ["SIGINT"] and outer.received == ["SIGINT", "SIGTERM"]
    err = capsys.readouterr().err
    assert "SIGINT received while venting the rig" in err and "SIGTERM received while saving" in err


def test_shields_of_the_same_name_nest(handlers) -> None:  # close() -> its vent
    before = {s: signal.getsignal(s) for s in ALL}
    with signals.shielded("venting the rig") as outer:
        with signals.shielded("venting the rig") as inner:
            signal.raise_signal(signal.SIGTERM)
        signal.raise_signal(signal.SIGHUP)  # the outer one still absorbs, the inner one is gone
    assert {s: signal.getsignal(s) for s in ALL} == before
    assert inner.received == ["SIGTERM"] and outer.received == ["SIGTERM", "SIGHUP"]
    assert no_shield_is_active()


def test_a_signal_during_the_set_up_of_a_shield_is_absorbed(handlers, monkeypatch) -> None:
    real, calls = signal.signal, []

    def signal_with_a_pending_ctrl_c(signum, handler):
        calls.append(signum)
        if len(calls) == 1:  # Python runs a pending SIGINT before it swaps the handler
            raise KeyboardInterrupt
        return real(signum, handler)

    monkeypatch.setattr(signals.signal, "signal", signal_with_a_pending_ctrl_c)
    with signals.shielded("venting the rig") as shield:
        ran = True  # the block runs all the same
    monkeypatch.undo()
    assert ran and shield.received == ["SIGINT"] and no_shield_is_active()


def test_install_makes_every_termination_signal_ctrl_c_and_is_idempotent(handlers) -> None:
    signals.install()
    signals.install()
    for signum in (
        signal.SIGTERM,
        signal.SIGHUP,
        signal.SIGQUIT,
        signal.SIGUSR1,
        signal.SIGALRM,
        signal.SIGRTMIN + 2,
    ):
        with pytest.raises(KeyboardInterrupt) as excinfo:
            signal.raise_signal(signum)
        assert str(excinfo.value) == signals.signal_name(signum)
    assert signals.signal_name(signal.SIGRTMIN + 2) == "SIGRTMIN+2"
    assert signals.signal_name(signal.SIGTERM) == "SIGTERM"
    with signals.shielded() as shield:  # and absorbed inside a shield
        signal.raise_signal(signal.SIGQUIT)
    assert shield.received == ["SIGQUIT"]


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_ctrl_c_raised_inside_a_finaliser_is_not_lost(handlers, signum: int) -> None:
    """A handler can run inside a finaliser (a ``__del__``; the import system's module locks
    have a weakref callback), whose exception Python prints and drops: the Ctrl-C must still
    reach the code that follows, as a plain one would."""
    signals.install()
    handled: list[str] = []

    class HandlesASignalInItsFinaliser:
        def __del__(self) -> None:
            try:
                signal.raise_signal(signum)  # its handler runs here and raises, inside __del__
            finally:
                handled.append("in __del__")

    with pytest.raises(KeyboardInterrupt) as excinfo:
        HandlesASignalInItsFinaliser()  # dropped at once: __del__ runs
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:  # the code that follows
            time.sleep(0.01)
    assert handled == ["in __del__"]
    assert str(excinfo.value) == ("" if signum == signal.SIGINT else signals.signal_name(signum))


def test_other_exceptions_of_a_finaliser_go_to_the_previous_hook(handlers) -> None:
    seen: list[BaseException] = []
    sys.unraisablehook = lambda unraisable: seen.append(unraisable.exc_value)
    signals.install()
    signals.install()  # once chained, not twice

    class FailsInItsFinaliser:
        def __del__(self) -> None:
            raise ValueError("a finaliser's own error")

    FailsInItsFinaliser()
    assert [str(e) for e in seen] == ["a finaliser's own error"]


def test_install_leaves_an_inherited_ignore_alone(handlers) -> None:
    signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as under nohup
    signals.install()
    assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
    assert signal.getsignal(signal.SIGTERM) != signal.SIG_DFL


def test_off_the_main_thread_nothing_changes(handlers) -> None:
    before = {s: signal.getsignal(s) for s in ALL}
    seen: list[object] = []

    def work() -> None:
        signals.install()
        with signals.shielded() as shield:
            seen.append(shield)

    thread = threading.Thread(target=work)
    thread.start()
    thread.join()
    assert len(seen) == 1 and {s: signal.getsignal(s) for s in ALL} == before


# ---------------------------------------------------------------- the plant's exits
class SignalDuringVent(FakeRig):
    """A fake rig on which signal ``signum`` (if set) arrives while it vents."""

    signum = 0

    def vent(self) -> None:
        super().vent()
        if self.signum:
            signal.raise_signal(self.signum)  # a second Ctrl-C, a SIGTERM from a supervisor
            self.calls.append("vented")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_cannot_cut_the_vent_of_close_short(handlers, capsys, signum) -> None:
    rig = SignalDuringVent([(0.0, 0.0), (10.0, 5.0)])
    plant = bare_plant(rig)
    plant.reset()
    plant.step(20)
    rig.signum = signum
    with signals.shielded("saving") as outer:
        plant.close()
    assert rig.calls[-4:] == ["vent", "vented", "read", "close"]  # vented, read back, closed
    name = signals.signal_name(signum)
    assert outer.received == [name]  # the caller learns of it
    assert f"{name} received while venting the rig: finishing that first" in capsys.readouterr().err


def test_a_signal_during_a_fault_vent_still_ends_in_the_fault(handlers) -> None:
    rig = SignalDuringVent([(0.0, 0.0), (200.0, 5.0)])  # then 200 kPa: over the limit
    plant = bare_plant(rig)
    plant.reset()
    rig.signum = signal.SIGINT
    with pytest.raises(PlantFault, match="vented to 0 kPa"):  # the fault, not KeyboardInterrupt
        plant.step(20)
    assert rig.calls[-3:] == ["vent", "vented", "read"]
    rig.signum = 0
    plant.close()


def test_the_exit_hook_is_registered_on_open_and_removed_by_close(monkeypatch) -> None:
    hooks: list[object] = []
    monkeypatch.setattr(hardware.atexit, "register", hooks.append)
    monkeypatch.setattr(hardware.atexit, "unregister", hooks.remove)
    rig = FakeRig([(0.0, 0.0)] * 2)
    plant = bare_plant(rig)
    plant.reset()
    plant.reset()  # opened once: one hook
    assert len(hooks) == 1
    plant.close()  # unregisters that hook (removing another would raise)
    plant.close()
    assert hooks == [] and rig.calls.count("close") == 1
    rig = FakeRig([(0.0, 0.0)] * 2)
    plant = bare_plant(rig)
    plant.reset()
    (hook,) = hooks
    hook()  # as at an interpreter exit with the rig open: the plant vents and closes it
    assert rig.calls[-3:] == ["vent", "read", "close"] and hooks == []


EXIT_WITHOUT_CLOSE = r"""
import sys
from pmoloc.plants.hardware import HardwarePlant
from pmoloc.plants.rig_config import HardwareOptions
from pmoloc.plants.serial_rig import SerialRig

plant = HardwarePlant(SerialRig(sys.argv[1], timeout_s=0.5, boot_s=1.0), u_min=0, u_max=120,
                      x_min=0, x_max=130, options=HardwareOptions(settle_s=0.0))
plant.reset()
plant.step(40)
if sys.argv[2] == "close":
    plant.close()
raise RuntimeError("a script that forgot close()")
"""


@pytest.mark.process
@pytest.mark.hardware
@pytest.mark.parametrize("close", [False, True], ids=["exit-without-close", "closed"])
def test_an_interpreter_exit_without_close_still_vents(emulator, close) -> None:
    emu, port = emulator()
    how = "close" if close else "exit"
    proc = subprocess.run(
        [sys.executable, "-c", EXIT_WITHOUT_CLOSE, port, how],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1 and "forgot close()" in proc.stderr
    last = len(emu.received) - emu.received[::-1].index("SET 40")
    assert emu.received[last : last + 2] == ["READ", "VENT"]  # vented once, at exit or by close
    assert vented_last(emu.received) and emu.command == 0.0  # and read back
    assert ("exiting without close(): venting the rig" in proc.stderr) is not close


def test_the_idle_monitor_holds_the_command_and_stops_at_a_fault() -> None:
    rig = FakeRig([(0.0, 0.0), (10.0, 50.0)] + [(10.0, 50.0)] * 500)
    plant = hardware.HardwarePlant(
        rig, u_min=0, u_max=120, x_min=0, x_max=130, options=HardwareOptions(settle_s=0.0)
    )
    plant.reset()
    plant.step(50)  # then away: the monitor re-sends SET 50 each period, then reads
    assert wait_for(lambda: rig.calls.count("set 50") >= 3)
    rig.readings[:] = [(300.0, 50.0)]  # 300 kPa: a fault, vented (and read back) by the monitor
    assert wait_for(lambda: plant.fault is not None)
    vented = len(rig.calls)
    time.sleep(0.5)  # the monitor must not pressurise a faulted rig again
    assert "set 50" not in rig.calls[rig.calls.index("vent", 2) :] and len(rig.calls) == vented
    with pytest.raises(PlantFault, match="while idle between steps: .*300.0 kPa above"):
        plant.step(50)
    plant.close()


# ---------------------------------------------------------------- the board watchdog
def test_the_emulated_board_watchdog() -> None:
    emu = Emulator(ACTUATORS["A"])
    assert emu.handle("HELLO") == b"RIG 1 emulator\n"
    assert emu.handle("WATCHDOG x").startswith(b"ERR WATCHDOG expects a period in ms")
    assert emu.handle("WATCHDOG -5").startswith(b"ERR ")
    assert emu.handle("WATCHDOG 200") == b"OK 200\n"
    assert emu.watchdog_deadline is None  # nothing to vent yet
    emu.handle("SET 50")
    deadline = emu.watchdog_deadline
    assert deadline is not None and not emu.poll_watchdog(deadline - 0.001)
    assert emu.command == 50.0
    assert emu.poll_watchdog(deadline)  # no SET for 200 ms: vented by the board
    assert emu.command == 0.0 and emu.events == ["watchdog: no SET for 200 ms, vented"]
    assert emu.handle("READ") == b"ERR watchdog: no SET for 200 ms, vented\n"  # reported once
    assert emu.handle("READ").startswith(b"DATA ")
    emu.handle("SET 30")
    emu.handle("VENT")  # a vented valve has nothing to hold: disarmed
    assert emu.watchdog_deadline is None
    emu.handle("SET 0")
    assert emu.watchdog_deadline is None
    emu.handle("SET 30")
    assert emu.watchdog_deadline is not None
    emu.handle("HELLO")  # a new session: the watchdog is off
    assert emu.watchdog_ms == 0 and emu.watchdog_deadline is None
    old = Emulator(ACTUATORS["A"], watchdog=False)  # firmware without it
    assert old.handle("WATCHDOG 200") == b"ERR unknown command 'WATCHDOG 200'\n"


@pytest.mark.hardware
def test_serial_rig_arms_the_watchdog_and_reports_its_vent(emulator) -> None:
    emu, port = emulator()
    rig = SerialRig(port, timeout_s=0.5, watchdog_ms=200)
    rig.open()
    assert emu.received == ["HELLO", "WATCHDOG 200"] and emu.watchdog_ms == 200
    rig.set_pressure(50)  # ... and no SET after it: the host "stalls"
    assert wait_for(lambda: emu.events)
    assert emu.command == 0.0
    with pytest.raises(RigWatchdog, match=r"board watchdog vented .*plant.watchdog_ms=200 ms"):
        rig.read()
    rig.read()  # reported once; the link is in step
    rig.close()


@pytest.mark.hardware
def test_a_rig_without_the_watchdog_is_a_clear_error(emulator) -> None:
    emu, port = emulator(watchdog=False)
    rig = SerialRig(port, timeout_s=0.5, watchdog_ms=500)
    plant = hardware.HardwarePlant(rig, u_min=0, u_max=120, x_min=0, x_max=130)
    with pytest.raises(PlantFault) as excinfo:
        plant.reset()
    message = str(excinfo.value)
    assert "unknown command 'WATCHDOG 500'" in message and "plant.watchdog_ms=0" in message
    assert "\n" not in message and port in message
    plant.close()
    assert "SET" not in " ".join(emu.received)  # nothing was pressurised


def test_the_watchdog_option_is_checked(pty_port) -> None:  # noqa: F811  (the fixture)
    act = type("Act", (), dict(u_min=0.0, u_max=120.0, x_min=0.0, x_max=130.0))
    base = {"name": "hardware", "backend": "serial", "port": pty_port, "dt": 0.1}
    for bad in (-1, 1.5, "500", True, float("inf"), 100):  # 100 ms < 5 periods at 10 Hz
        with pytest.raises(ConfigError) as excinfo:
            build_hardware({**base, "watchdog_ms": bad}, act)
        assert excinfo.value.key == "plant.watchdog_ms"
    assert build_hardware({**base, "watchdog_ms": 500}, act).backend.watchdog_ms == 500
    assert build_hardware(base, act).backend.watchdog_ms == 0  # off by default
    nidaq = {"name": "hardware", "backend": "nidaqmx", "watchdog_ms": 500}
    with pytest.raises(ConfigError) as excinfo:
        build_hardware(nidaq, act)
    assert excinfo.value.key == "plant.watchdog_ms" and "no board watchdog" in str(excinfo.value)


DRIVER = r"""
import os, select, sys
from pmoloc.plants.serial_rig import SerialRig

rig = SerialRig(sys.argv[1], timeout_s=0.5, boot_s=1.0, watchdog_ms=int(sys.argv[2]))
rig.open()
print("applied", rig.set_pressure(60.0), flush=True)
while True:  # a controller: holds 60 kPa (SET every 50 ms); one READ per line of input
    try:
        if not select.select([0], [], [], 0.05)[0]:
            rig.set_pressure(60.0)
            continue
        lines = os.read(0, 1024).count(b"\n")
        if not lines:
            break
        for _ in range(lines):
            print("DATA", *rig.read(), flush=True)
    except Exception as exc:
        print(type(exc).__name__, exc, flush=True)
"""


def driver(port: str, watchdog_ms: int) -> subprocess.Popen:
    """A controller process holding 60 kPa on the rig, refreshing it, reading on request."""
    proc = subprocess.Popen(
        [sys.executable, "-c", DRIVER, port, str(watchdog_ms)],
        cwd=ROOT,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().split() == ["applied", "60.0"]
    return proc


@pytest.mark.process
@pytest.mark.hardware
@pytest.mark.parametrize("watchdog_ms", [300, 0], ids=["watchdog", "no-watchdog"])
def test_sigkill_of_the_controller_leaves_the_vent_to_the_board(emulator, watchdog_ms) -> None:
    emu, port = emulator()
    proc = driver(port, watchdog_ms)
    proc.kill()  # SIGKILL: nothing of the controller runs any more
    proc.communicate(timeout=10)
    sent = emu.received[2:] if watchdog_ms else emu.received[1:]
    assert emu.received[0] == "HELLO" and set(sent) == {"SET 60"}  # no vent from the host
    if watchdog_ms:
        assert emu.received[1] == "WATCHDOG 300"
        assert wait_for(lambda: emu.events)
        assert emu.command == 0.0 and emu.events == ["watchdog: no SET for 300 ms, vented"]
    else:  # what SIGKILL cannot do without it: the valve holds 60 kPa
        time.sleep(1.0)
        assert not emu.poll_watchdog() and emu.command == 60.0 and emu.events == []


@pytest.mark.process
@pytest.mark.hardware
def test_a_stopped_controller_is_vented_by_the_board_and_told_so_on_resume(emulator) -> None:
    emu, port = emulator()
    proc = driver(port, 300)
    try:
        proc.send_signal(signal.SIGSTOP)  # Ctrl-Z, a debugger: the valve would hold 60 kPa
        assert wait_for(lambda: emu.events) and emu.command == 0.0
        proc.send_signal(signal.SIGCONT)
        proc.stdin.write("read\n")
        proc.stdin.flush()
        first = proc.stdout.readline()  # to its refresh or to the READ, whichever came first
        assert first.startswith("RigWatchdog ") and "plant.watchdog_ms=300" in first, first
        proc.stdin.write("read\n")
        proc.stdin.flush()
        assert proc.stdout.readline().startswith("DATA ")  # in step again
    finally:
        proc.kill()
        proc.communicate(timeout=10)


# ---------------------------------------------------------------- run.py, real signals
def wait_for_tracking(proc: subprocess.Popen, series: Path) -> None:
    """Wait until run.py streams tracking rows (20 initial samples, then 10 more)."""

    def tracking() -> bool:
        assert proc.poll() is None, proc.communicate()
        return series.exists() and len(series.read_text().splitlines()) > 30

    assert wait_for(tracking, timeout=120)


def check_killed(tmp_path: Path, emu: Emulator, proc: subprocess.Popen, name: str) -> str:
    """The run ended KILLED on signal ``name`` with the rig vented and every sample kept;
    returns its stderr."""
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (out, err)
    assert "nan" not in out.lower(), out  # no summary of NaNs before "run KILLED"
    assert f"run KILLED: interrupted ({name})" in err, err
    assert vented_last(emu.received)  # the last word to the rig: vented, read back
    assert emu.command == 0.0
    lines = (tmp_path / "out" / "timeseries.csv").read_text().splitlines()
    width = len(lines[0].split(","))
    assert lines[0].startswith("t,") and all(len(r.split(",")) == width for r in lines)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "KILLED"
    assert len(lines) - 1 == summary["realtime"]["rt_steps"]  # every sample taken is a row
    run = mlflow_run(tmp_path)
    assert run.info.status == "KILLED"
    assert name in run.data.tags["failure_reason"], run.data.tags["failure_reason"]
    return err


SIGNALS = [signal.SIGHUP, signal.SIGQUIT, signal.SIGTERM, signal.SIGINT]


@pytest.mark.process
@pytest.mark.hardware
@pytest.mark.parametrize("signum", SIGNALS, ids=[signals.signal_name(s) for s in SIGNALS])
def test_a_signal_to_run_py_vents_keeps_every_sample_and_marks_the_run_killed(
    emulator, tmp_path: Path, signum
) -> None:
    emu, port = emulator()
    proc = run_py(tmp_path, port)
    wait_for_tracking(proc, tmp_path / "out" / "timeseries.csv")
    proc.send_signal(signum)
    check_killed(tmp_path, emu, proc, signals.signal_name(signum))


class SecondCtrlC(Emulator):
    """Sends the controller a second SIGINT when the vent of its shutdown arrives, and
    answers that ``VENT`` only a while later: the signal lands in the middle of venting."""

    proc: subprocess.Popen | None = None

    def handle(self, line: str) -> bytes | None:
        if line == "VENT" and self.proc is not None:
            proc, self.proc = self.proc, None
            proc.send_signal(signal.SIGINT)
            time.sleep(0.3)
        return super().handle(line)


@pytest.mark.process
@pytest.mark.hardware
def test_a_second_ctrl_c_during_the_shutdown_is_absorbed(emulator, tmp_path: Path) -> None:
    emu, port = emulator(SecondCtrlC)
    proc = run_py(tmp_path, port)
    wait_for_tracking(proc, tmp_path / "out" / "timeseries.csv")
    emu.proc = proc
    proc.send_signal(signal.SIGINT)
    err = check_killed(tmp_path, emu, proc, "SIGINT")
    assert emu.proc is None  # the second SIGINT was sent
    assert "SIGINT received while venting the rig: finishing that first" in err
    assert "Traceback" not in err


@pytest.mark.process
@pytest.mark.hardware
def test_sigkill_of_run_py_with_the_board_watchdog(emulator, tmp_path: Path) -> None:
    emu, port = emulator()
    # u_min = 10 kPa: every command of the run pressurises, so the watchdog stays armed
    proc = run_py(tmp_path, port, "plant.watchdog_ms=500", "actuator.u_min=10")
    series = tmp_path / "out" / "timeseries.csv"
    wait_for_tracking(proc, series)
    assert emu.received[1] == "WATCHDOG 500" and emu.watchdog_deadline is not None
    proc.kill()
    proc.communicate(timeout=30)
    assert wait_for(lambda: emu.events)
    assert emu.command == 0.0 and emu.received[-1] != "VENT"  # vented by the board itself
    lines = series.read_text().splitlines()  # the samples streamed so far are kept, whole
    assert len(lines) > 30 and all(len(r.split(",")) == len(lines[0].split(",")) for r in lines)
    # what SIGKILL cannot do: nothing of the process ran, the run is left RUNNING
    assert not (tmp_path / "out" / "summary.json").exists()
    assert mlflow_run(tmp_path).info.status == "RUNNING"


# ---------------------------------------------------------------- the emulator's arguments
@pytest.mark.hardware
@pytest.mark.parametrize(
    ("args", "argument"),
    [
        (["--speed", "0"], "--speed"),
        (["--speed", "nan"], "--speed"),
        (["--unit", "-1"], "--unit"),
        (["--drop-every", "-2"], "--drop-every"),
        (["--version", "2 3"], "--version"),
        (["--actuator", "{text}"], "--actuator"),
        (["--actuator", "{binary}"], "--actuator"),
        (["--actuator", "{bad_physics}"], "--actuator"),
        (["--actuator", "{dir}"], "--actuator"),
        (["--actuator", "/dev/zero"], "--actuator"),
        (["--actuator", "D"], "--actuator"),
    ],
)
def test_bad_emulator_arguments_end_in_one_line(
    tmp_path: Path, args, argument, monkeypatch
) -> None:
    """The emulator's command line (its ``main``, in this process: what it refuses is decided
    before an emulator starts; a real ``python -m pmoloc.plants.emulator`` exits 2 on a bad
    argument in test_safety_rig's command-line test)."""
    from pmoloc.plants import emulator

    def start(self) -> str:  # a refused argument never gets this far; an accepted one fails
        raise AssertionError(f"the emulator started with {args}")

    monkeypatch.setattr(emulator.Emulator, "start", start)
    (tmp_path / "text").write_text("just some notes\n")
    (tmp_path / "binary").write_bytes(b"\xff\xfe\x00\x01")
    (tmp_path / "bad_physics").write_text("physics:\n  p_max: -1\n")
    paths = {k: str(tmp_path / k) for k in ("text", "binary", "bad_physics")}
    args = [a.format(**paths, dir=tmp_path) for a in args]
    if "--actuator" not in args:
        args = ["--actuator", "A", *args]
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        with pytest.raises(SystemExit) as exit_:  # argparse's error: status 2
            emulator.main(args)
    assert exit_.value.code == 2 and stdout.getvalue() == ""
    lines = stderr.getvalue().splitlines()
    assert len(lines) == 1 and f"error: argument {argument}: " in lines[0], stderr.getvalue()
    assert "Traceback" not in stderr.getvalue()
