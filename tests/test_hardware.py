"""``plant=hardware`` without a rig: the serial path end to end against the emulator on a real
pseudo-terminal, every injected fault, the protocol's errors, the nidaqmx channel and
calibration logic with a fake ``nidaqmx``, and the real-time schedule's timing."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from shared import new_store

from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController
from pmoloc.errors import ConfigError, PlantFault
from pmoloc.loop import LoopConfig, run_closed_loop
from pmoloc.plants import hardware
from pmoloc.plants.emulator import Emulator, load_physics
from pmoloc.plants.hardware import HardwarePlant, build_hardware
from pmoloc.plants.nidaq_rig import LinearCalibration, NidaqConfig, NidaqRig, physical_channel
from pmoloc.plants.rig_config import HardwareOptions, RigBackend
from pmoloc.plants.serial_rig import RigError, SerialRig
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim
from pmoloc.references import Steps
from pmoloc.types import Decision, Plant

pytestmark = pytest.mark.hardware
ACT = SimpleNamespace(name="A", u_min=0.0, u_max=120.0, x_min=0.0, x_max=130.0)
FAST = HardwareOptions(settle_s=0.2)


def bare_plant(rig: RigBackend) -> HardwarePlant:
    """A plant on a fake backend with Table I bounds: no settling wait, no idle monitor."""
    opts = HardwareOptions(settle_s=0.0, watch_idle=False)
    return HardwarePlant(rig, u_min=0, u_max=120, x_min=0, x_max=130, options=opts)


def plant_on(port: str, options: HardwareOptions = FAST, timeout_s: float = 0.2) -> HardwarePlant:
    rig = SerialRig(port, timeout_s=timeout_s, boot_s=0.5)
    return HardwarePlant(rig, u_min=0, u_max=120, x_min=0, x_max=130, options=options)


def vented_last(received: list[str]) -> bool:
    """The last word to the rig was a vent, read back: ``VENT`` then only ``READ``s (at least
    one: the vent's verification)."""
    if "VENT" not in received:
        return False
    tail = received[len(received) - received[::-1].index("VENT") :]
    return bool(tail) and all(r == "READ" for r in tail)


def controller() -> PmolocController:
    return PmolocController(
        PmolocConfig(u_min=0.0, u_max=120.0, x_min=0.0, x_max=130.0, num_candidates=120)
    )


# ---------------------------------------------------------------- end to end
def test_emulator_speaks_the_protocol() -> None:
    emu = Emulator(ACTUATORS["A"])
    assert emu.handle("HELLO") == b"RIG 1 emulator\n"
    assert emu.handle("SET 50.4") == b"OK 50\n"
    assert emu.handle("SET 999") == b"OK 120\n"  # the rig clamps to its valve's range
    assert emu.handle("SET abc").startswith(b"ERR ")
    assert emu.handle("READ").startswith(b"DATA ")
    assert emu.handle("VENT") == b"OK 0\n"
    assert emu.handle("FOO") == b"ERR unknown command 'FOO'\n"
    assert emu.received == ["HELLO", "SET 50.4", "SET 999", "SET abc", "READ", "VENT", "FOO"]
    conf = Path(__file__).resolve().parents[1] / "conf" / "actuator" / "B.yaml"
    assert load_physics(str(conf)) == ACTUATORS["B"]


@pytest.mark.process
def test_emulator_command_line() -> None:
    conf = Path(__file__).resolve().parents[1] / "conf" / "actuator" / "C.yaml"
    cmd = [
        sys.executable,
        "-m",
        "pmoloc.plants.emulator",
        "--actuator",
        str(conf),
        "--disconnect-after",
        "3",
    ]
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
        try:
            first = proc.stdout.readline().split()
            assert first[0] == "PTY" and first[1].startswith("/dev/")
            rig = SerialRig(first[1], timeout_s=0.5)
            rig.open()  # 1: HELLO
            assert rig.rig_name == "emulator-C" and rig.set_pressure(50.0) == 50.0  # 2
            rig.read()  # 3, then the emulator disconnects and exits
            with pytest.raises(PlantFault, match="disconnected"):
                rig.read()
            rig.close()
            assert proc.wait(5) == 0
        finally:
            proc.kill()


def test_plant_on_the_emulator_follows_the_simulator(emulator) -> None:
    _, port = emulator()
    plant = plant_on(port)
    assert isinstance(plant, Plant) and plant.name == f"hardware:serial {port}"
    assert abs(plant.reset()[0]) < 2.0
    sim = SoftActuatorSim(ACTUATORS["A"], seed=1)
    levels = [30.0, 60.0, 90.0]
    finals, sims = [], []
    for u in levels:
        for _ in range(12):
            x, xs = plant.step(u), sim.step(u)
        finals.append(x[0])
        sims.append(xs[0])
        assert abs(x[1] - u) < 3.0  # the valve feedback follows the command
    plant.close()
    assert np.all(np.diff(finals) > 15.0), finals  # the angle rises with pressure
    np.testing.assert_allclose(finals, sims, atol=3.0)  # and as the simulator's does


def test_closed_loop_pmoloc_on_the_emulator(emulator) -> None:
    emu, port = emulator()
    plant = plant_on(port)
    loop = LoopConfig(num_init_samples=20, init_high=120.0)
    res = run_closed_loop(plant, controller(), Steps([40, 80], 1.0).segments(0.1), loop)
    assert res.status == "FINISHED", res.reason
    assert len(res.timeseries.rows) == 40 and len(res.iterations) == 2
    assert res.metrics.final_tracking_error < 15.0, res.metrics
    assert vented_last(emu.received) and emu.command == 0.0  # close() vents, reads it back
    stats = plant.timing_stats()
    assert stats["steps"] == 40 and "jitter_p99_ms" in stats  # its size: the benchmark's


# ---------------------------------------------------------------- faults
FAULTS = [  # injected fault, loop options, what the reason says, rows kept
    pytest.param({"drop_every": 25}, {}, "no reply to 'READ'", 10, id="drop-timeout"),
    pytest.param({"garbage_every": 25}, {}, "garbage reply to 'READ'", 10, id="garbage"),
    pytest.param({"nan_after": 20}, {}, "invalid reading: angle nan", 8, id="nan-angle"),
    pytest.param({"stuck_valve": True}, {"init_low": 40.0}, "valve stuck", 3, id="stuck-valve"),
    pytest.param({"disconnect_after": 20}, {}, "disconnected", 8, id="disconnect"),
]


@pytest.mark.parametrize(("fault", "loop_kw", "reason", "rows"), FAULTS)
def test_each_fault_vents_and_fails_the_run_keeping_the_samples(
    emulator, fault, loop_kw, reason, rows
) -> None:
    emu, port = emulator(**fault)
    options = HardwareOptions(settle_s=0.2, stuck_steps=3)
    plant = plant_on(port, options)
    loop = LoopConfig(**{"num_init_samples": 20, "init_high": 120.0, **loop_kw})
    res = run_closed_loop(plant, controller(), Steps([40], 1.0).segments(0.1), loop)
    assert res.status == "FAILED"
    assert res.reason.startswith("PlantFault: ") and reason in res.reason, res.reason
    assert "\n" not in res.reason and port in res.reason
    assert len(res.timeseries.rows) == rows  # every sample before the fault is kept
    assert plant.fault is not None
    if "disconnect_after" in fault:  # nothing can reach the rig: the message says so
        assert "VENT FAILED" in res.reason and "> VENT" in plant.backend.history
    else:
        assert "vented to 0 kPa" in res.reason
        vents = [r for r in emu.received if r != "READ"][-2:]
        assert vents == ["VENT", "VENT"]  # at the fault, and again by close()
        assert vented_last(emu.received)  # each read back


def test_a_fault_latches_until_reset(emulator) -> None:
    _, port = emulator(nan_after=6)
    plant = plant_on(port)
    plant.reset()
    plant.step(10)
    with pytest.raises(PlantFault, match="invalid reading"):
        plant.step(10)
    with pytest.raises(PlantFault, match="invalid reading"):
        plant.step(10)  # no command is sent after a fault
    plant.close()


def test_the_idle_monitor_vents_while_the_loop_is_away(emulator) -> None:
    emu, port = emulator(nan_after=8)
    plant = plant_on(port)
    plant.reset()  # requests 1-3
    plant.step(50), plant.step(50)  # 4-7
    time.sleep(0.6)  # "learning": the monitor re-sends SET 50 (8), its READ 9 gets a NaN angle
    assert emu.received[7] == "SET 50" and "VENT" in emu.received[8:]
    with pytest.raises(PlantFault, match="while idle between steps: .*invalid reading"):
        plant.step(50)
    plant.close()


def test_ctrl_c_vents_and_kills_the_run(emulator) -> None:
    emu, port = emulator()

    class Interrupted(PmolocController):
        def act(self, x, r) -> Decision:
            raise KeyboardInterrupt

    plant = plant_on(port)
    ctrl = Interrupted(PmolocConfig(u_min=0.0, u_max=120.0, x_min=0.0, x_max=130.0))
    res = run_closed_loop(plant, ctrl, Steps([40], 0.5).segments(0.1), LoopConfig(10))
    assert res.status == "KILLED" and len(res.timeseries.rows) == 10
    assert vented_last(emu.received)


class FakeRig:
    """A scripted backend: readings from a list, every call logged."""

    name = "fake rig"

    def __init__(self, readings, fail_vent: bool = False) -> None:
        self.readings, self.fail_vent, self.calls = list(readings), fail_vent, []

    def open(self) -> None:
        self.calls.append("open")

    def set_pressure(self, kpa: float) -> float:
        self.calls.append(f"set {kpa:g}")
        return kpa

    def read(self) -> tuple[float, float]:
        self.calls.append("read")
        if not self.readings:  # the script is over: at rest, vented
            return (0.0, 0.0)
        item = self.readings.pop(0)
        if isinstance(item, Exception):
            raise item
        return item

    def vent(self) -> None:
        self.calls.append("vent")
        if self.fail_vent:
            raise OSError("device gone")

    def close(self) -> None:
        self.calls.append("close")


@pytest.mark.parametrize(
    ("reading", "message"),
    [
        ((40.0, 141.0), r"angle 141.0 deg beyond the safety limits \[-10, 140\] deg"),
        ((40.0, -11.0), "angle -11.0 deg beyond the safety limits"),
        ((141.0, 60.0), "pressure 141.0 kPa above the safety limit 140 kPa"),
        ((math.nan, 60.0), "invalid reading: angle 60.0 deg, pressure nan kPa"),
        (RigError("fake rig: rig error on 'READ': flex sensor open circuit"), "open circuit"),
        (ValueError("boom"), "fake rig: READ failed: ValueError: boom"),
    ],
)
def test_safety_vents_first_then_raises_one_line(reading, message) -> None:
    rig = FakeRig([(0.0, 0.0), reading])
    plant = bare_plant(rig)
    assert isinstance(rig, RigBackend)
    plant.reset()
    with pytest.raises(PlantFault, match=message) as excinfo:
        plant.step(200.0)  # clamped to u_max
    assert rig.calls == ["open", "vent", "read", "set 120", "read", "vent", "read"]  # read back
    assert str(excinfo.value).endswith("; vented to 0 kPa (read back 0.0 kPa)")
    assert "\n" not in str(excinfo.value)
    plant.close()
    plant.close()  # idempotent
    assert rig.calls[-3:] == ["vent", "read", "close"] and rig.calls.count("close") == 1


def test_a_failed_vent_is_reported_and_close_never_raises() -> None:
    rig = FakeRig([(0.0, 0.0), (0.0, 200.0)], fail_vent=False)
    plant = bare_plant(rig)
    plant.reset()
    rig.fail_vent = True
    with pytest.raises(PlantFault, match="VENT FAILED .*device gone.* may still be pressurised"):
        plant.step(10.4)
    assert rig.calls[3] == "set 10"  # rounded to 1 kPa
    plant.close()  # logs, does not raise
    assert plant.vent_error == "OSError: device gone"


# ---------------------------------------------------------------- protocol errors
def test_wrong_protocol_version_is_a_clear_error(emulator) -> None:
    _, port = emulator(version=2)
    plant = plant_on(port)
    with pytest.raises(PlantFault, match=r"rig speaks version '2', pmoloc speaks version 1"):
        plant.reset()
    plant.close()


def test_err_replies_carry_the_devices_message(emulator) -> None:
    _, port = emulator()
    rig = SerialRig(port, timeout_s=0.2)
    rig.open()
    assert rig.rig_name == "emulator"
    with pytest.raises(RigError, match=r"rig error on 'SET abc': SET expects a pressure in kPa"):
        rig.request("SET abc", "OK")
    with pytest.raises(RigError, match="unknown command 'JUMP'"):
        rig.request("JUMP", "OK")
    assert rig.set_pressure(30) == 30.0  # the link is still in step after an error
    rig.vent()
    rig.close()


def test_no_rig_on_the_port(tmp_path) -> None:
    plant = plant_on(str(tmp_path / "ttyNONE"))
    with pytest.raises(PlantFault, match="cannot open the port") as excinfo:
        plant.reset()
    assert "VENT" not in str(excinfo.value)  # nothing was opened, nothing to vent
    plant.close()


# ---------------------------------------------------------------- builder and config
@pytest.fixture
def pty_port():
    """A real terminal device path (a pseudo-terminal's slave) for builders that check it."""
    import os

    master, slave = os.openpty()
    yield os.ttyname(slave)
    os.close(master)
    os.close(slave)


def test_builder_checks_the_config(tmp_path, pty_port) -> None:
    base = {"name": "hardware", "backend": "serial", "port": None, "dt": 0.1}
    with pytest.raises(ConfigError) as excinfo:
        build_hardware(base, ACT)
    assert excinfo.value.key == "plant.port"
    for key, value in [
        ("backend", "usb"),
        ("bogus", 1),
        ("safety_margin_deg", -1),
        ("timeout_s", 0),
        ("stuck_steps", 1.5),
    ]:
        with pytest.raises(ConfigError) as excinfo:
            build_hardware({**base, "port": "/dev/ttyX", key: value}, ACT)
        assert excinfo.value.key == f"plant.{key}"
    plant = build_hardware({**base, "port": pty_port}, ACT)  # sends nothing to the device
    assert isinstance(plant, HardwarePlant) and plant.dt == 0.1


def test_conf_plant_hardware_composes_and_builds(pty_port) -> None:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from pmoloc.config.build import Actuator

    conf = Path(__file__).resolve().parents[1] / "conf"
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose("config", overrides=["plant=hardware", f"plant.port={pty_port}"])
    c = OmegaConf.to_container(cfg, resolve=True)
    p = c["plant"]
    assert (p["name"], p["backend"], p["dt"]) == ("hardware", "serial", 0.1)
    plant = build_hardware(p, Actuator.from_config(c["actuator"]))
    assert plant.name == f"hardware:serial {pty_port}"
    assert (plant.u_max, plant.angle_limits) == (120.0, (-10.0, 140.0))
    nd = dict(p["nidaqmx"], ai_angle_calibration={"volts": [1.0, 3.0], "values": [0, 90]})
    cfg = NidaqConfig.from_config(nd)
    assert cfg.channels == {"ao": "Dev1/ao0", "ai_pressure": "Dev1/ai0", "ai_angle": "Dev1/ai1"}


# ---------------------------------------------------------------- nidaqmx without a device
def test_calibrations() -> None:
    itv = LinearCalibration.from_config({"volts": [0, 10], "values": [0, 900]}, "k")
    assert (itv.gain, itv.offset) == (90.0, 0.0) and itv.to_volts(60) == pytest.approx(2 / 3)
    mon = LinearCalibration.from_config({"gain": 225, "offset": -225}, "k")
    assert mon.to_value(1.0) == 0.0 and mon.to_value(5.0) == 900.0
    for bad, key in [
        ({"volts": [1, 1], "values": [0, 9]}, "k.volts"),
        ({"gain": 0}, "k"),
        ({"volts": [1], "values": [0, 9]}, "k.volts"),
        ({"slope": 2}, "k"),
        ("90", "k"),
    ]:
        with pytest.raises(ConfigError) as excinfo:
            LinearCalibration.from_config(bad, "k")
        assert excinfo.value.key == key
    assert physical_channel("Dev1", "ai3") == "Dev1/ai3"
    assert physical_channel("Dev1", "Dev2/ai3") == "Dev2/ai3"
    with pytest.raises(ConfigError) as excinfo:
        NidaqConfig.from_config({})
    assert excinfo.value.key == "plant.nidaqmx.ai_angle_calibration"
    with pytest.raises(ConfigError) as excinfo:
        NidaqConfig.from_config({"ai_angle_calibration": {"gain": 1}, "terminal": "XYZ"})
    assert excinfo.value.key == "plant.nidaqmx.terminal"


def fake_nidaqmx(ai_volts, follows: bool = False):
    """A stand-in for the ``nidaqmx`` module recording channels and writes; ``follows``: the
    pressure monitor's voltage follows the last AO write (an ITV that applies its command, with
    the typical calibrations: 90 kPa/V in, 225 kPa/V above 1 V out)."""
    log = SimpleNamespace(ao=[], ai=[], writes=[], closed=0)

    class Task:
        def __init__(self) -> None:
            self.ao_channels = SimpleNamespace(add_ao_voltage_chan=self._ao)
            self.ai_channels = SimpleNamespace(add_ai_voltage_chan=self._ai)

        def _ao(self, name, min_val, max_val):
            log.ao.append((name, min_val, max_val))

        def _ai(self, name, terminal_config, min_val, max_val):
            log.ai.append((name, terminal_config, min_val, max_val))

        def write(self, v):
            log.writes.append(v)

        def read(self):
            if follows and log.writes:
                return [1.0 + 90.0 * log.writes[-1] / 225.0, ai_volts[1]]
            return list(ai_volts)

        def close(self):
            log.closed += 1

    terminals = SimpleNamespace(RSE="RSE", DIFFERENTIAL="DIFF (old name)")
    module = SimpleNamespace(Task=Task, constants=SimpleNamespace(TerminalConfiguration=terminals))
    return module, log


def test_nidaq_rig_with_a_fake_driver() -> None:
    cfg = NidaqConfig.from_config(
        {
            "ai_angle_calibration": {"volts": [1.0, 3.0], "values": [0, 90]},
            "device": "Dev3",
            "terminal": "DIFF",
        }
    )
    module, log = fake_nidaqmx([1.2, 2.0], follows=True)
    rig = NidaqRig(cfg, nidaqmx_module=module)
    plant = HardwarePlant(
        rig,
        u_min=0,
        u_max=120,
        x_min=0,
        x_max=130,
        options=HardwareOptions(settle_s=0.0, stuck_steps=0),
    )
    x = plant.reset()
    assert log.ao == [("Dev3/ao0", 0.0, 5.0)]
    assert log.ai == [
        ("Dev3/ai0", "DIFF (old name)", -10.0, 10.0),
        ("Dev3/ai1", "DIFF (old name)", -10.0, 10.0),
    ]
    np.testing.assert_allclose(x, [45.0, 0.0], atol=1e-12)  # 2 V: 45 deg; vented: 1 V, 0 kPa
    assert rig.set_pressure(60.0) == pytest.approx(60.0)
    assert log.writes[-1] == pytest.approx(60 / 90)
    assert rig.set_pressure(900.0) == pytest.approx(450.0)  # the USB-6009's AO stops at 5 V
    plant.close()
    assert log.writes[-1] == 0.0 and log.closed == 2


def test_missing_nidaqmx_is_a_clear_error(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # import nidaqmx -> ImportError
    section = {
        "name": "hardware",
        "backend": "nidaqmx",
        "nidaqmx": {"ai_angle_calibration": {"gain": 45.0, "offset": -45.0}},
    }
    with pytest.raises(ConfigError, match=r'pip install "pmoloc\[nidaq\]".*NI-DAQmx driver') as e:
        build_hardware(section, ACT)
    assert e.value.key == "plant.backend"
    rig = NidaqRig(NidaqConfig.from_config(section["nidaqmx"]))
    with pytest.raises(PlantFault, match=r"pmoloc\[nidaq\]"):
        rig.open()


# ---------------------------------------------------------------- timing
def test_three_seconds_at_10_hz_keep_the_schedule(emulator) -> None:
    _, port = emulator()
    plant = plant_on(port)
    plant.reset()
    t0 = time.monotonic()
    for k in range(30):
        plant.step(60.0 if k < 15 else 20.0)
    elapsed = time.monotonic() - t0
    stats = plant.timing_stats()
    plant.close()
    print("timing, 30 steps at 10 Hz:", stats)
    # behaviour only: real-time quality (jitter, deadline misses) is measured by the benchmark,
    # never asserted in a test (a loaded machine would fail it)
    assert stats["steps"] == 30 and {"jitter_p99_ms", "deadline_misses"} <= set(stats)
    assert elapsed >= 2.95  # it keeps the 10 Hz schedule: 30 periods take at least 3 s


class FakeClock:
    """``time.monotonic`` and ``time.sleep`` of a clock that moves only when told (or slept)."""

    def __init__(self) -> None:
        self.now = 1000.0

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(0.0, seconds)


def test_a_late_step_counts_its_missed_deadlines_and_says_how_late(monkeypatch) -> None:
    clock = FakeClock()
    monkeypatch.setattr(hardware, "time", clock)  # the schedule on a clock of its own
    rig = FakeRig([(0.0, 0.0)] + [(30.0, 25.0)] * 3)
    plant = bare_plant(rig)
    plant.reset()
    plant.step(30)
    assert plant.last_late_ms == 0.0  # on time
    clock.now += 0.35  # the caller is away 0.35 s: its tick passed 0.25 s ago, 3 ticks missed
    t = clock.now
    plant.step(30)
    assert plant.last_late_ms == pytest.approx(250.0)  # the loop's late_ms column
    assert clock.now - t == pytest.approx(0.1)  # re-anchored: the command still held one period
    plant.step(30)
    assert plant.last_late_ms == 0.0
    stats = plant.timing_stats()
    plant.close()
    assert (stats["steps"], stats["deadline_misses"], stats["late_steps"]) == (3, 3, 1)
    assert stats["max_late_ms"] == pytest.approx(250.0)


# ---------------------------------------------------------------- run.py on the emulator
ROOT = Path(__file__).resolve().parent.parent


def default_signals() -> None:
    """In the child: the signals the tests send at their default action, whatever the test
    process inherited (a shell without job control starts background jobs ignoring SIGINT)."""
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT):
        signal.signal(signum, signal.SIG_DFL)


def run_py_on_emulator(tmp_path: Path, port: str, *extra: str) -> subprocess.Popen:
    args = [
        sys.executable,
        "run.py",
        "plant=hardware",
        f"plant.port={port}",
        "plant.settle_s=0.2",
        "loop.num_init_samples=20",
        "reference=steps",
        "reference.values=[40,80,40,80]",
        f"mlflow.tracking_uri=sqlite:///{tmp_path}/mlflow.db",
        f"hydra.run.dir={tmp_path}/out",
        *extra,
    ]
    new_store(tmp_path / "mlflow.db", cwd=ROOT)  # a fresh store (a copy of the session's)
    return subprocess.Popen(
        args,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_signals,
    )


def mlflow_run(tmp_path: Path):
    import mlflow

    client = mlflow.MlflowClient(f"sqlite:///{tmp_path}/mlflow.db")
    exps = [e.experiment_id for e in client.search_experiments()]
    (run,) = client.search_runs(exps)
    return run


@pytest.mark.process
def test_sigterm_mid_run_vents_keeps_the_samples_and_marks_the_run_killed(
    emulator, tmp_path: Path
) -> None:
    emu, port = emulator()
    proc = run_py_on_emulator(tmp_path, port)
    series = tmp_path / "out" / "timeseries.csv"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:  # wait until tracking has started (rows streamed)
        if series.exists() and len(series.read_text().splitlines()) > 30:
            break
        time.sleep(0.2)
    proc.send_signal(15)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert "KILLED" in err and "SIGTERM" in err
    rows = series.read_text().splitlines()
    assert rows[0].startswith("t,iteration,reference,angle,pressure,u,u_opt,v") and len(rows) > 30
    assert "VENT" in emu.received
    run = mlflow_run(tmp_path)
    assert run.info.status == "KILLED"
    assert "SIGTERM" in run.data.tags["failure_reason"]


@pytest.mark.process
def test_a_sensor_fault_through_run_py_fails_the_run_with_the_reason(
    emulator, tmp_path: Path
) -> None:
    emu, port = emulator(nan_after=60)
    proc = run_py_on_emulator(tmp_path, port)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, (out, err)
    last = err.strip().splitlines()[-1]
    assert last.startswith("run FAILED:") and "nan" in last.lower()
    assert "VENT" in emu.received
    run = mlflow_run(tmp_path)
    assert run.info.status == "FAILED" and "nan" in run.data.tags["failure_reason"].lower()
    rows = (tmp_path / "out" / "timeseries.csv").read_text().splitlines()
    assert len(rows) > 20  # the initial samples (and any tracking ones) are kept
