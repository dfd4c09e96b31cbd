"""A rig proven safe, not assumed safe: verified vents, checked applied pressure, caps that bind,
bounded periods, bounded board replies, a port checked before anything is logged, a console that
can go away, and the Gymnasium env's checks matching ``run.py``'s.

The boards that lie are the emulator's fault modes (``lie_vent``, ``apply_fraction``) on a real
pseudo-terminal, and a real ``python run.py plant=hardware`` talks to them. Behaviour only: no
test asserts a duration.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_faults_sweep import run_here
from test_hardware import (
    ROOT,
    FakeRig,
    bare_plant,
    controller,
    default_signals,
    fake_nidaqmx,
    mlflow_run,
    plant_on,
    vented_last,
)
from test_hardware import run_py_on_emulator as run_py

from pmoloc.config.build import build_experiment
from pmoloc.errors import ConfigError, PlantFault
from pmoloc.loop import LoopConfig, run_closed_loop
from pmoloc.plants.emulator import Emulator
from pmoloc.plants.hardware import HardwarePlant
from pmoloc.plants.nidaq_rig import NidaqConfig, NidaqRig
from pmoloc.plants.rig_config import MIN_DT_S, HardwareOptions
from pmoloc.plants.serial_rig import SerialRig
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim
from pmoloc.references import Steps
from pmoloc.results import TIMESERIES_COLUMNS
from pmoloc.types import Decision

PY = sys.executable


def series_of(path: Path) -> dict[str, np.ndarray]:
    """``timeseries.csv`` as columns."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    data = np.array([[float(v) for v in line.split(",")] for line in lines[1:]]).reshape(
        -1, len(header)
    )
    return {name: data[:, j] for j, name in enumerate(header)}


def one_line_config_error(proc: subprocess.CompletedProcess, key: str) -> str:
    """The run refused a value: exit 2, one line naming ``key``, no traceback."""
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"config error: {key}:" in lines[0], proc.stderr
    return lines[0]


def run_py_sync(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    """``python run.py *args`` logging to ``<tmp_path>/mlflow.db`` (not created beforehand) with
    its output in ``<tmp_path>/out``, by ``run.py``'s entry function in this process: for what
    a run refuses or computes off the rig (no signal, no rig on the other side)."""
    return run_here(tmp_path, *args, store=False).proc


# ---------------------------------------------------------------- verified vents
class HoldsPressure(FakeRig):
    """A valve that answers VENT as if it vented, and keeps its pressure (plus ``offset``)."""

    def __init__(self, offset: float = 0.0) -> None:
        super().__init__([])
        self.pressure, self.offset = 0.0, offset

    def set_pressure(self, kpa: float) -> float:
        self.calls.append(f"set {kpa:g}")
        self.pressure = kpa
        return kpa

    def read(self) -> tuple[float, float]:
        self.calls.append("read")
        return self.pressure + self.offset, 40.0

    def vent(self) -> None:  # "OK 0"
        self.calls.append("vent")


def test_a_vent_that_leaves_pressure_is_a_danger_not_a_success(capsys) -> None:
    rig = HoldsPressure()
    opts = HardwareOptions(settle_s=0.0, watch_idle=False, vent_timeout_s=0.2)
    plant = HardwarePlant(rig, u_min=0, u_max=120, x_min=0, x_max=130, options=opts)
    plant.reset()
    plant.step(33)
    plant.close()  # never raises
    assert plant.danger is not None and plant.danger.startswith("DANGER: hardware:fake rig")
    assert "it reads 33.0 kPa" in plant.danger and "safe_pressure_kpa=5" in plant.danger
    assert rig.calls.count("read") > 3  # read back until the timeout
    err = capsys.readouterr().err
    assert sum(line.startswith("DANGER:") for line in err.splitlines()) == 1  # said once


def test_a_fault_whose_vent_is_not_verified_says_danger() -> None:
    rig = HoldsPressure(offset=50.0)  # 100 kPa commanded reads 150: above u_max + margin
    opts = HardwareOptions(settle_s=0.0, watch_idle=False, vent_timeout_s=0.1, stuck_steps=0)
    plant = HardwarePlant(rig, u_min=0, u_max=120, x_min=0, x_max=130, options=opts)
    rig.offset = 0.0
    plant.reset()
    rig.offset = 50.0
    with pytest.raises(PlantFault) as excinfo:
        plant.step(100)
    message = str(excinfo.value)
    assert "above the safety limit" in message and "; DANGER: " in message
    assert "vented to 0 kPa" not in message and "\n" not in message
    plant.close()


def test_a_reset_that_cannot_vent_refuses_to_start() -> None:
    rig = FakeRig([(40.0, 20.0)] * 1000)  # the actuator never empties
    opts = HardwareOptions(settle_s=0.0, watch_idle=False, vent_timeout_s=0.1)
    plant = HardwarePlant(rig, u_min=0, u_max=120, x_min=0, x_max=130, options=opts)
    with pytest.raises(PlantFault, match="DANGER: .*40.0 kPa"):
        plant.reset()
    assert not any(c.startswith("set") for c in rig.calls)  # nothing was commanded
    plant.close()


@pytest.mark.process
def test_a_board_that_lies_about_venting_fails_the_run_and_exits_non_zero(
    emulator, tmp_path: Path
) -> None:
    emu, port = emulator(lie_vent=True)
    proc = run_py(tmp_path, port, "reference.values=[60]", "reference.step_duration_s=1.0")
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, (out, err)
    assert emu.command > 5.0  # the board kept its pressure, as it would on a real rig
    dangers = [ln for ln in err.splitlines() if ln.startswith("DANGER:")]
    assert len(dangers) == 1 and port in dangers[0] and "vent it by hand" in dangers[0], err
    assert err.strip().splitlines()[-1].startswith("run FAILED: DANGER:"), err
    assert "Traceback" not in err
    run = mlflow_run(tmp_path)
    assert run.info.status == "FAILED"
    assert run.data.tags["danger"].startswith("DANGER:")
    assert run.data.tags["failure_reason"].startswith("DANGER:")
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "FAILED" and summary["danger"].startswith("DANGER:")
    rows = series_of(tmp_path / "out" / "timeseries.csv")
    assert len(rows["t"]) == 30  # every sample kept


@pytest.mark.process
def test_sigterm_on_a_board_that_lies_about_venting_is_a_danger_too(
    emulator, tmp_path: Path
) -> None:
    emu, port = emulator(lie_vent=True, speed=1.0)
    proc = run_py(tmp_path, port, "actuator.u_min=20")  # pressurised at every step
    series = tmp_path / "out" / "timeseries.csv"
    deadline = time.monotonic() + 120
    while not (series.exists() and len(series.read_text().splitlines()) > 25):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode != 0, (out, err)
    assert any(ln.startswith("DANGER:") for ln in err.splitlines()), err
    run = mlflow_run(tmp_path)
    reason = run.data.tags["failure_reason"]
    assert run.info.status == "FAILED" and reason.startswith("DANGER:") and "SIGTERM" in reason
    assert emu.command >= 20.0  # still pressurised: what the DANGER line says


EXIT_WITHOUT_CLOSE = r"""
import sys
from pmoloc.plants.hardware import HardwarePlant
from pmoloc.plants.rig_config import HardwareOptions
from pmoloc.plants.serial_rig import SerialRig

plant = HardwarePlant(SerialRig(sys.argv[1], timeout_s=0.5, boot_s=1.0), u_min=0, u_max=120,
                      x_min=0, x_max=130, options=HardwareOptions(settle_s=0.0, vent_timeout_s=0.3))
plant.reset()
plant.step(40)
raise RuntimeError("a script that forgot close()")
"""


@pytest.mark.process
def test_the_exit_hook_verifies_its_vent(emulator) -> None:
    emu, port = emulator(lie_vent=True)
    proc = subprocess.run(
        [PY, "-c", EXIT_WITHOUT_CLOSE, port], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode != 0
    assert "exiting without close(): venting the rig" in proc.stderr
    assert any(ln.startswith("DANGER:") for ln in proc.stderr.splitlines()), proc.stderr
    assert vented_last(emu.received) and emu.command == 40.0  # it read back, and it says so


def test_a_vent_that_works_is_read_back_on_the_emulator(emulator) -> None:
    emu, port = emulator()
    plant = plant_on(port)
    plant.reset()
    for _ in range(5):
        plant.step(80)
    plant.close()
    assert plant.danger is None and emu.command == 0.0 and vented_last(emu.received)
    assert plant.last_vent_kpa <= plant.options.safe_pressure_kpa


# ---------------------------------------------------------------- applied pressure
def test_a_board_that_applies_half_is_a_fault(emulator) -> None:
    emu, port = emulator(apply_fraction=0.5)
    plant = plant_on(port)
    plant.reset()
    with pytest.raises(PlantFault) as excinfo:
        plant.step(14)
    message = str(excinfo.value)
    assert (
        "SET 14 kPa but the rig applied 7 kPa" in message and "applied_tolerance_kpa=1" in message
    )
    assert "vented to 0 kPa" in message
    plant.close()
    assert emu.command == 0.0


@pytest.mark.process
def test_a_board_that_applies_half_fails_a_run_py_run(emulator, tmp_path: Path) -> None:
    emu, port = emulator(apply_fraction=0.5)
    proc = run_py(tmp_path, port)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, (out, err)
    last = err.strip().splitlines()[-1]
    assert last.startswith("run FAILED: PlantFault:") and "but the rig applied" in last
    run = mlflow_run(tmp_path)
    assert run.info.status == "FAILED" and "but the rig applied" in run.data.tags["failure_reason"]
    assert emu.command == 0.0


def test_the_idle_monitor_checks_the_applied_pressure_too() -> None:
    class HalvesLater(FakeRig):
        halve = False

        def set_pressure(self, kpa: float) -> float:
            self.calls.append(f"set {kpa:g}")
            return kpa / 2 if self.halve else kpa

    rig = HalvesLater([(0.0, 0.0), (50.0, 50.0)] + [(50.0, 50.0)] * 500)
    plant = HardwarePlant(
        rig, u_min=0, u_max=120, x_min=0, x_max=130, options=HardwareOptions(settle_s=0.0)
    )
    plant.reset()
    plant.step(50)
    rig.halve = True  # then away: the monitor's re-sent SET 50 is answered 25
    deadline = time.monotonic() + 30
    while plant.fault is None and time.monotonic() < deadline:
        time.sleep(0.05)
    with pytest.raises(PlantFault, match="while idle between steps: .*the rig applied 25 kPa"):
        plant.step(50)
    plant.close()


def test_timeseries_records_the_applied_pressure(emulator) -> None:
    assert TIMESERIES_COLUMNS[-1] == "u_applied"
    col = TIMESERIES_COLUMNS.index
    sim = SoftActuatorSim(ACTUATORS["A"], seed=0)
    loop = LoopConfig(num_init_samples=10)
    res = run_closed_loop(sim, controller(), Steps([40], 0.5).segments(0.1), loop)
    rows = np.array(res.timeseries.rows)
    # the simulator's valve: the command rounded to 1 kPa and clipped to [0, p_max]
    expected = np.clip(np.floor(rows[:, col("u")] + 0.5), 0.0, 120.0)
    np.testing.assert_array_equal(rows[:, col("u_applied")], expected)
    _, port = emulator()
    res = run_closed_loop(plant_on(port), controller(), Steps([40], 0.5).segments(0.1), loop)
    rows = np.array(res.timeseries.rows)
    assert res.status == "FINISHED", res.reason
    np.testing.assert_array_equal(rows[:, col("u_applied")], np.floor(rows[:, col("u")] + 0.5))


def test_nidaq_vent_is_read_back_from_the_itv_monitor_and_a_clipped_command_is_a_fault() -> None:
    cfg = NidaqConfig.from_config(
        {"ai_angle_calibration": {"volts": [1.0, 3.0], "values": [0, 90]}}
    )
    module, log = fake_nidaqmx([1.2, 2.0], follows=True)  # the monitor follows the AO
    rig = NidaqRig(cfg, nidaqmx_module=module)
    # u_max 500 kPa: above the USB-6009's 5 V (450 kPa on the ITV2050's 0-10 V input)
    opts = HardwareOptions(settle_s=0.0, stuck_steps=0, watch_idle=False, pressure_margin_kpa=400)
    plant = HardwarePlant(rig, u_min=0, u_max=500, x_min=0, x_max=130, options=opts)
    plant.reset()
    plant.step(60)
    with pytest.raises(PlantFault, match="SET 500 kPa but the rig applied 450 kPa"):
        plant.step(500)
    plant.close()
    assert plant.danger is None and log.writes[-1] == 0.0
    stuck, log = fake_nidaqmx([1.0 + 100 / 225, 2.0])  # the monitor says 100 kPa, always
    rig = NidaqRig(cfg, nidaqmx_module=stuck)
    opts = HardwareOptions(settle_s=0.0, stuck_steps=0, watch_idle=False, vent_timeout_s=0.1)
    plant = HardwarePlant(rig, u_min=0, u_max=120, x_min=0, x_max=130, options=opts)
    with pytest.raises(PlantFault, match=r"DANGER: hardware:nidaqmx Dev1: .*it reads 100.0 kPa"):
        plant.reset()
    plant.close()


# ---------------------------------------------------------------- caps that bind
class Hostile:
    """A controller that asks for far more (and less) than any bound allows."""

    name = "hostile"

    def __init__(self) -> None:
        self.k = 0

    def learn(self, X, U, Y) -> None:
        pass

    def begin_iteration(self, ref) -> None:
        pass

    def act(self, x, r) -> Decision:
        self.k += 1
        return Decision(u=999.0 if self.k % 3 else -50.0, u_opt=math.nan)


def test_no_command_exceeds_the_tightest_cap_on_the_sim_and_on_the_emulator(emulator) -> None:
    from pmoloc.loop import command_bounds

    loop = LoopConfig(num_init_samples=10, init_low=0.0, init_high=200.0)  # beyond every cap
    segments = Steps([40, 60], 0.5).segments(0.1)
    col = TIMESERIES_COLUMNS.index
    sim = SoftActuatorSim(ACTUATORS["A"], seed=0)
    assert command_bounds(sim, Hostile(), (10.0, 60.0)) == (10.0, 60.0)
    res = run_closed_loop(sim, Hostile(), segments, loop, u_bounds=(10.0, 60.0))
    rows = np.array(res.timeseries.rows)
    assert res.status == "FINISHED", res.reason
    assert rows[:, col("u")].max() == 60.0 and rows[:, col("u")].min() == 10.0
    assert rows[:, col("u_applied")].max() == 60.0
    emu, port = emulator()
    res = run_closed_loop(plant_on(port), Hostile(), segments, loop, u_bounds=(10.0, 60.0))
    assert res.status == "FINISHED", res.reason
    sent = [float(r.split()[1]) for r in emu.received if r.startswith("SET ")]
    assert len(sent) >= 20 and max(sent) == 60.0 and min(sent) == 10.0  # every SET in the cap


def test_the_plant_and_controller_bounds_compose_to_the_tightest() -> None:
    from pmoloc.loop import command_bounds

    sim = SoftActuatorSim(ACTUATORS["C"])  # p_max 100
    ctrl = controller()  # its config: [0, 120]
    assert command_bounds(sim, ctrl, (0.0, 150.0)) == (0.0, 100.0)
    assert command_bounds(sim, ctrl, (5.0, 90.0)) == (5.0, 90.0)
    with pytest.raises(ConfigError) as excinfo:
        command_bounds(sim, ctrl, (110.0, 150.0))
    assert excinfo.value.key == "actuator.u_max"


def test_a_controller_bound_is_refused_with_the_real_keys(tmp_path: Path) -> None:
    proc = run_py_sync(tmp_path, "smoke=true", "+controller.u_max=60")
    line = one_line_config_error(proc, "controller.u_max")
    assert "actuator.u_max" in line and "sigma_c" in line  # where to set it, the real keys
    for bound in ("'u_min'", "'u_max'", "'x_min'", "'x_max'"):
        assert bound not in line.split("expected one of")[1]
    assert not (tmp_path / "mlflow.db").exists() or not mlflow_runs(tmp_path)


def mlflow_runs(tmp_path: Path) -> list:
    import mlflow

    client = mlflow.MlflowClient(f"sqlite:///{tmp_path}/mlflow.db")
    return client.search_runs([e.experiment_id for e in client.search_experiments()])


def test_the_actuator_cap_binds_a_run_py_run(tmp_path: Path) -> None:
    proc = run_py_sync(tmp_path, "smoke=true", "actuator.u_max=60", "loop.init_high=200")
    assert proc.returncode == 0, (proc.stdout, proc.stderr)
    rows = series_of(tmp_path / "out" / "timeseries.csv")
    assert rows["u"].max() <= 60.0 and rows["u_applied"].max() <= 60.0


# ---------------------------------------------------------------- bounded periods
#: each case's overrides, in one process whose address space is capped at 2 GiB (an unbounded
#: period's arrays would exceed it: a MemoryError, not a refusal); one JSON line a case: the
#: status a refusal has (2) or 0, and what was printed
DT_PROBE = r"""
import json, resource, sys
resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))  # 2 GiB: an unbounded one fails
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from pmoloc.config.build import build_experiment
from pmoloc.errors import ConfigError
for overrides in json.loads(sys.argv[2]):
    with initialize_config_dir(config_dir=sys.argv[1], version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    try:
        build_experiment(OmegaConf.to_container(cfg, resolve=True))
        print(json.dumps([0, ""]), flush=True)
    except ConfigError as exc:
        print(json.dumps([2, str(exc)]), flush=True)
"""
DT_CASES = {
    "sim": ["plant.dt=1e-9"],
    "hardware-1e-9": ["plant=hardware", "plant.dt=1e-9"],
    "hardware-10ms": ["plant=hardware", "plant.dt=0.01", "plant.port=/dev/ptmx"],
}


@pytest.fixture(scope="module")
def dt_probe() -> tuple[subprocess.CompletedProcess, dict[str, tuple[int, str]]]:
    """Every case of :data:`DT_CASES` built in one capped process (the cap is a process's
    limit: it cannot be set on the test process); the process and each case's result."""
    proc = subprocess.run(
        [PY, "-c", DT_PROBE, str(ROOT / "conf"), json.dumps(list(DT_CASES.values()))],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = proc.stdout.splitlines()
    results = {case: tuple(json.loads(line)) for case, line in zip(DT_CASES, lines, strict=False)}
    return proc, results


@pytest.mark.parametrize(
    ("case", "floor"),
    [("sim", "0.005"), ("hardware-1e-9", "0.005"), ("hardware-10ms", "0.02")],
)
@pytest.mark.process
def test_plant_dt_below_what_the_plant_can_do_is_refused(dt_probe, case, floor) -> None:
    proc, results = dt_probe
    assert proc.returncode == 0 and case in results, (proc.stdout, proc.stderr)
    code, printed = results[case]
    assert code == 2, (proc.stdout, proc.stderr)
    assert printed.startswith("config error: plant.dt: expected a control period >= " + floor)
    assert "Traceback" not in proc.stderr


def test_the_smallest_period_still_builds() -> None:
    from test_configs import resolved

    from pmoloc.config.build import MIN_DT

    assert build_experiment(resolved([f"plant.dt={MIN_DT}"])).plant.dt == MIN_DT


@pytest.mark.process
def test_sigterm_during_a_long_rig_step_vents_and_kills_the_run(emulator, tmp_path: Path) -> None:
    emu, port = emulator()
    proc = run_py(tmp_path, port, "plant.dt=5.0", "reference.step_duration_s=10")  # 5 s a step
    deadline = time.monotonic() + 120
    while not any(r.startswith("SET ") for r in emu.received):  # inside the first step
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert vented_last(emu.received) and emu.command == 0.0
    assert mlflow_run(tmp_path).info.status == "KILLED"


# ---------------------------------------------------------------- board replies, ports
class Flood(Emulator):
    """A board that answers READ with 27 KB of noise (after 8 requests), and HELLO with a
    name of ``name_chars`` characters."""

    name_chars = 200

    def handle(self, line: str) -> bytes | None:
        reply = super().handle(line)  # recorded, answered as the emulator would
        if line == "HELLO":
            return f"RIG 1 {'N' * self.name_chars}\n".encode("ascii")
        if line == "READ" and len(self.received) > 8:
            return f"DATA {'9' * 27_000}\n".encode("ascii")
        return reply


@pytest.mark.process
def test_board_garbage_is_quoted_short(emulator, tmp_path: Path) -> None:
    emu, port = emulator(cls=Flood)
    proc = run_py(tmp_path, port)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, (out, err)
    assert max(len(line) for line in err.splitlines()) < 1000, max(map(len, err.splitlines()))
    from pmoloc.plants.serial_rig import MAX_REPLY_BYTES

    assert f"more than {MAX_REPLY_BYTES} bytes without a newline" in err
    reason = mlflow_run(tmp_path).data.tags["failure_reason"]
    assert len(reason) < 1000 and "bytes)" in reason
    assert emu.command == 0.0


def test_a_long_hello_name_is_cut(emulator) -> None:
    emu, port = emulator(cls=Flood)
    rig = SerialRig(port, timeout_s=0.5, boot_s=0.5)
    rig.open()
    assert rig.rig_name == "N" * 64
    from pmoloc.plants.serial_rig import QUOTE_CHARS

    assert all(len(h) < QUOTE_CHARS + 40 for h in rig.history)
    rig.close()
    emu.name_chars = 5000  # longer than any reply: garbage, quoted short
    with pytest.raises(PlantFault, match="more than 256 bytes without a newline") as excinfo:
        rig.open()
    assert len(str(excinfo.value)) < 400


@pytest.mark.parametrize("kind", ["dev-zero", "text-file", "missing", "directory"])
def test_a_bad_port_is_one_line_before_anything_is_logged(tmp_path: Path, kind) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("not a rig\n")
    port = {
        "dev-zero": "/dev/zero",
        "text-file": str(text),
        "missing": "/dev/ttyNOSUCH0",
        "directory": str(tmp_path),
    }[kind]
    proc = run_py_sync(tmp_path, "plant=hardware", f"plant.port={port}")
    line = one_line_config_error(proc, "plant.port")
    assert port in line
    assert not (tmp_path / "mlflow.db").exists() or not mlflow_runs(tmp_path)


# ---------------------------------------------------------------- a console that goes away
@pytest.mark.process
def test_a_closed_stdout_does_not_fail_a_rig_run(emulator, tmp_path: Path) -> None:
    emu, port = emulator()
    proc = run_py(tmp_path, port, "reference.values=[40,80]")
    proc.stdout.readline()  # `| head -1`: one line, then the pipe is closed
    proc.stdout.close()
    err = proc.stderr.read()
    proc.wait(timeout=300)
    assert proc.returncode == 0, err
    assert "BrokenPipeError" not in err and "Traceback" not in err, err
    assert "warning: stdout is closed (Broken pipe)" in err
    run = mlflow_run(tmp_path)
    assert run.info.status == "FINISHED"
    assert vented_last(emu.received) and emu.command == 0.0


def test_a_guarded_stream_drops_what_it_cannot_write() -> None:
    from pmoloc.console import GuardedStream

    r, w = os.pipe()
    os.close(r)  # the reader is gone: every write is EPIPE
    stream = open(w, "w", buffering=1)  # noqa: SIM115  (closed below)
    old = signal.signal(signal.SIGPIPE, signal.SIG_IGN)
    try:
        guarded = GuardedStream(stream, "stderr")
        assert guarded.write("a line\n") == 7 and guarded.lost == "Broken pipe"
        guarded.write("more\n")
        guarded.flush()
        stream.close()  # the rest went to /dev/null: closing finds nothing to complain about
    finally:
        signal.signal(signal.SIGPIPE, old)


# ---------------------------------------------------------------- the Gymnasium env
@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"block_angle": -50}, "block_angle"),
        ({"block_angle": 500.0}, "block_angle"),
        ({"block_angle": "30"}, "block_angle"),
        ({"block_angle": True}, "block_angle"),
        ({"block_stiffness": -1.0}, "block_stiffness"),
        ({"block_stiffness": "1"}, "block_stiffness"),
        ({"dt": 1e-9}, "dt"),
        ({"dt": "0.1"}, "dt"),
    ],
)
def test_the_env_refuses_what_run_py_refuses(kwargs, key) -> None:
    from pmoloc.integrations.envs import SoftActuatorEnv

    with pytest.raises(ConfigError) as excinfo:
        SoftActuatorEnv("A", **kwargs)
    assert excinfo.value.key == key


def test_run_py_refuses_the_same_block_angle(tmp_path: Path) -> None:
    proc = run_py_sync(tmp_path, "plant.block_angle=-50")
    one_line_config_error(proc, "plant.block_angle")


@pytest.mark.parametrize("action", ["50", True, 50 + 0j, np.array(["50"]), [None]])
def test_the_env_refuses_actions_that_are_not_pressures(action) -> None:
    from pmoloc.integrations.envs import SoftActuatorEnv

    env = SoftActuatorEnv("A", reference="steps", reference_kwargs={"values": [30]})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="expected one finite pressure"):
        env.step(action)
    _, _, _, _, info = env.step(np.array([50.0], np.float32))  # a pressure is fine
    assert info["u_applied"] == 50.0
    _, _, _, _, info = env.step(np.array([70]))  # integers are real numbers too
    assert info["u_applied"] == 70.0


@pytest.mark.process
def test_emulator_fault_flags_on_the_command_line() -> None:
    cmd = [
        PY,
        "-m",
        "pmoloc.plants.emulator",
        "--actuator",
        "A",
        "--lie-vent",
        "--apply-fraction",
        "0.5",
    ]
    with subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_signals
    ) as proc:
        try:
            port = proc.stdout.readline().split()[1]
            rig = SerialRig(port, timeout_s=0.5)
            rig.open()
            assert rig.set_pressure(14) == 7.0  # applies half, and says so
            rig.vent()  # "OK 0": no exception, although it did not vent
            time.sleep(0.3)
            assert rig.read()[0] > 5.0  # the pressure is still there
            rig.close()
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(10)
    bad = subprocess.run(
        [*cmd[:5], "--apply-fraction", "2"], capture_output=True, text=True, timeout=60
    )
    assert bad.returncode == 2 and "argument --apply-fraction: expected a number in [0, 1]" in (
        bad.stderr
    )


def test_hardware_min_dt_is_the_documented_floor() -> None:
    with pytest.raises(ConfigError) as excinfo:
        HardwareOptions(dt=MIN_DT_S / 2)
    assert excinfo.value.key == "plant.dt" and f"{MIN_DT_S:g}" in excinfo.value.message
    assert HardwareOptions(dt=MIN_DT_S).dt == MIN_DT_S
    bare_plant(FakeRig([]))  # the defaults are valid
