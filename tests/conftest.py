"""Fixtures shared by the test modules.

Expensive things happen once a session: one MLflow store initialised (every fresh store is a
copy, :func:`shared.new_store`), one ``run.py smoke=true`` run and one joblib multirun read by
every test that only reads their results. A test that starts a Python process (a ``run.py``,
``python -m ...``, a multirun, a process pool, the MLflow server) is marked ``process``:
``make test-fast`` leaves those out, and a test that starts one unmarked fails saying so.
"""

from __future__ import annotations

import hashlib
import multiprocessing.process
import os
import signal
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import shared
from shared import Cli, describe, new_store, run_cli

from pmoloc import numerics
from pmoloc.plants.emulator import Emulator
from pmoloc.plants.sim import ACTUATORS
from pmoloc.tracking import runcache

# One thread for torch and the BLAS from the first test on, as every run sets for itself
# (pmoloc.numerics): a test that fits a GP before any run has set it would otherwise spin two
# OpenMP workers against the other busy core and take tens of times longer on a loaded machine.
numerics.use_threads(1)

#: fixtures that start Python processes (here and in the test modules): a test using one is
#: marked ``process``
PROCESS_FIXTURES = {"smoke_run", "joblib_multirun", "study_dir", "server", "bad_job_sweep"}
SHARED_RUN = "joblib_multirun"  #: the costliest session fixture: its readers share a worker

_started: list[str] = []  # the Python processes started by this process since the last test
_total = {"processes": 0}


def _is_python(executable: object, args: object) -> bool:
    """Whether a ``subprocess.Popen`` starts a Python interpreter: this one, another
    ``python*``, or a console script of this environment (``mlflow server``)."""
    argv = [str(a) for a in args] if isinstance(args, list | tuple) else [str(args)]
    program = str(executable) if executable else (argv[0] if argv else "")
    if program in (sys.executable, os.path.realpath(sys.executable)):
        return True
    name = os.path.basename(program)
    return name.startswith("python") or os.path.dirname(program) == os.path.dirname(sys.executable)


def _audit(event: str, args: tuple) -> None:
    if event == "subprocess.Popen" and _is_python(args[0], args[1]):
        argv = args[1]
        _started.append((" ".join(map(str, argv)) if isinstance(argv, list) else str(argv))[:120])


sys.addaudithook(_audit)  # audit hooks cannot be removed: this one only appends to a list
_start = multiprocessing.process.BaseProcess.start


def _counted_start(self: multiprocessing.process.BaseProcess) -> None:
    _started.append(f"multiprocessing {self.name}")
    _start(self)


multiprocessing.process.BaseProcess.start = _counted_start  # type: ignore[method-assign]


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    _started.clear()
    yield
    _total["processes"] += len(_started)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    outcome = yield
    report = outcome.get_result()
    if call.when == "teardown" and _started and item.get_closest_marker("process") is None:
        if not report.failed:
            report.outcome = "failed"
            report.longrepr = (
                f"{item.nodeid} started {len(_started)} Python process(es) unmarked: mark it "
                f"@pytest.mark.process (make test-fast leaves those out); first: {_started[0]}"
            )


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    shared_run = {item.path for item in items if SHARED_RUN in getattr(item, "fixturenames", ())}
    for item in items:
        if PROCESS_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.process)
        # the batches of `pytest -n N --dist loadgroup` (make test): a file's tests on one
        # worker (its module fixtures made once), and the files that read the shared joblib
        # multirun on one worker with it (a second would run it again)
        if item.get_closest_marker("xdist_group") is None:  # a test may name its own batch
            batch = SHARED_RUN if item.path in shared_run else item.path.name
            item.add_marker(pytest.mark.xdist_group(batch))


def pytest_sessionfinish(session: pytest.Session) -> None:
    worker = getattr(session.config, "workeroutput", None)
    if worker is not None:  # an xdist worker: its count goes to the controller
        worker["processes"] = _total["processes"]


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error) -> None:  # the controller, as each xdist worker ends
    _total["processes"] += getattr(node, "workeroutput", {}).get("processes", 0)


def pytest_terminal_summary(terminalreporter) -> None:
    terminalreporter.write_line(f"python processes started by the tests: {_total['processes']}")


@pytest.fixture(scope="session", autouse=True)
def _session_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The session's temporary directory, and a run cache in it for the session's fixtures:
    the suite writes nothing to the checkout's run cache (``.cache/runs``) or to one a user's
    ``PMOLOC_RUN_CACHE`` names, where a second ``make test`` would find the first one's
    runs."""
    base = tmp_path_factory.getbasetemp()
    shared.set_session_dir(base)
    with pytest.MonkeyPatch.context() as env:
        env.setenv(runcache.CACHE_ENV, str(base / "run-cache" / "session"))
        yield base


@pytest.fixture(autouse=True)
def _own_run_cache(
    request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch, _session_dir: Path
) -> None:
    """Every test, and every process it starts, has a run cache of its own: a figure a test
    runs is computed, whatever another test ran before it (a run read from a cache logs no
    MLflow run)."""
    key = hashlib.sha256(request.node.nodeid.encode()).hexdigest()[:16]
    monkeypatch.setenv(runcache.CACHE_ENV, str(_session_dir / "run-cache" / key))


@pytest.fixture
def fresh_store(tmp_path: Path) -> str:
    """The URI of a fresh, empty MLflow store at ``tmp_path / "mlflow.db"`` (a copy of the
    session's initialised one)."""
    return new_store(tmp_path / "mlflow.db")


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Cli:
    """``python run.py smoke=true`` once a session, for the tests that read what it wrote."""
    cli = run_cli(tmp_path_factory.mktemp("smoke"), "smoke=true")
    assert cli.proc.returncode == 0, describe(cli)
    return cli


@pytest.fixture(scope="session")
def joblib_multirun(tmp_path_factory: pytest.TempPathFactory) -> Cli:
    """One joblib multirun of 6 smoke jobs (PMOLOC and ILMPC, seeds 0-2, one job per core)
    once a session, for the tests that read what it wrote."""
    cli = run_cli(
        tmp_path_factory.mktemp("multirun"),
        "-m",
        "controller=pmoloc,ilmpc",
        "seed=0,1,2",
        "smoke=true",
        "hydra/launcher=joblib",
        out_key="hydra.sweep.dir",
    )
    assert cli.proc.returncode == 0, describe(cli)
    return cli


@pytest.fixture
def emulator() -> Iterator:
    """Factory: ``emulator(cls=Emulator, **options) -> (emulator, port)``: an emulated rig of
    actuator A on a fresh pseudo-terminal; every one started is stopped after the test."""
    started: list[Emulator] = []

    def start(cls: type[Emulator] = Emulator, **kwargs) -> tuple[Emulator, str]:
        emu = cls(ACTUATORS["A"], **kwargs)
        started.append(emu)
        return emu, emu.start()

    yield start
    for emu in started:
        emu.stop()


@pytest.fixture(autouse=True, scope="session")
def _ctrl_c_is_keyboard_interrupt() -> None:
    """The signal dispositions of a Python started from a terminal (Ctrl-C raises
    KeyboardInterrupt, the termination signals are not ignored), also when the suite was
    started in the background by a script or under ``nohup``, which start it with SIGINT,
    SIGQUIT or SIGHUP ignored: the signal tests check what the library does with them, not
    how pytest was launched (tests of an inherited ignore set it themselves)."""
    from pmoloc.signals import TERMINATING

    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    for signum in TERMINATING:
        if signal.getsignal(signum) is signal.SIG_IGN:
            signal.signal(signum, signal.SIG_DFL)


@pytest.fixture(autouse=True)
def _signal_handlers_restored() -> Iterator[None]:
    """Every test starts with the handlers the one before it found: a test that runs a loop,
    a figure or run.py in this process installs handlers, and a later test of signal
    handling must not depend on the order the suite runs in."""
    from pmoloc.signals import TERMINATING

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, *TERMINATING)}
    hook = sys.unraisablehook  # pmoloc.signals.install chains its own to it
    yield
    sys.unraisablehook = hook
    for signum, handler in saved.items():
        if handler is not None and signal.getsignal(signum) is not handler:
            signal.signal(signum, handler)
