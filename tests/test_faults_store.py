"""Faults of the store and the outputs: nothing measured is lost.

Real components: real SQLite stores, a second process holding the store locked
(``BEGIN EXCLUSIVE``), four processes creating one new store at once, real signals. A full
disk is injected: a file that takes part of a line and then refuses with ``ENOSPC``, or a
``savefig`` that raises. No test asserts a duration: "the loop did not wait" is shown by what
the loop did while another process held the store.
"""

from __future__ import annotations

import builtins
import copy
import csv
import errno
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import matplotlib.figure
import mlflow
import numpy as np
import pytest
from shared import new_store

from pmoloc.controllers.ilmpc import IlmpcConfig, IlmpcController
from pmoloc.errors import OutputError, StoreError
from pmoloc.loop import LoopConfig, run_closed_loop
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim
from pmoloc.references import Steps
from pmoloc.results import TIMESERIES_COLUMNS, Timeseries
from pmoloc.runner import run_experiment
from pmoloc.tracking import store as store_module
from pmoloc.tracking.store import QueuedCalls, RetryingClient
from pmoloc.tracking.tracker import RunTracker

ROOT = Path(__file__).resolve().parents[1]

#: a second process holding a SQLite database exclusively locked: prints "locked", releases on
#: a line on stdin (or after 120 s, so that a test that fails does not hang)
HOLD_LOCK = """
import sqlite3, sys, threading
con = sqlite3.connect(sys.argv[1], isolation_level=None, timeout=60)
con.execute("BEGIN EXCLUSIVE")
print("locked", flush=True)
done = threading.Event()
threading.Thread(target=lambda: (sys.stdin.readline(), done.set()), daemon=True).start()
done.wait(120)
con.execute("ROLLBACK")
print("released", flush=True)
"""

#: one process creating a RunTracker on a store: imports first, then "ready", then waits for a
#: line on stdin (so that all processes open the store at the same moment)
CREATE_RUN = """
import sys
import mlflow.store.tracking.sqlalchemy_store
from pmoloc.tracking.tracker import RunTracker
print("ready", flush=True)
sys.stdin.readline()
tracker = RunTracker(sys.argv[2], "race", "run", tracking_uri=sys.argv[1])
tracker.end()
print("run", tracker.run_id, flush=True)
"""


class LockHolder:
    """A second process holding the SQLite file ``db`` exclusively locked until :meth:`release`."""

    def __init__(self, db: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", HOLD_LOCK, str(db)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stdout.readline().strip() == "locked"

    @property
    def holding(self) -> bool:
        return self.proc.poll() is None

    def release(self) -> None:
        if self.holding:
            self.proc.stdin.write("\n")
            self.proc.stdin.flush()
        self.proc.wait(timeout=60)


@pytest.fixture(scope="module")
def smoke_config() -> dict:
    """``run.py smoke=true controller=ilmpc`` (3 iterations, no GP: a quick real run)."""
    from experiments.runner import compose_run

    return compose_run(["smoke=true", "controller=ilmpc"])


def config_for(base: dict, uri: str) -> dict:
    cfg = copy.deepcopy(base)
    cfg["mlflow"]["tracking_uri"] = uri
    return cfg


def sqlite_uri(db: Path) -> str:
    return f"sqlite:///{db}"


def mlflow_run(uri: str, run_id: str):
    return mlflow.MlflowClient(tracking_uri=uri).get_run(run_id)


def assert_every_iteration_metric_logged(uri: str, outcome) -> None:
    """MLflow holds every iteration's tracking error, at 6 significant digits."""
    client = mlflow.MlflowClient(tracking_uri=uri)
    history = client.get_metric_history(outcome.run_id, "tracking_error")
    logged = {m.step: m.value for m in history}
    expected = {r.index: r.tracking_error for r in outcome.result.iterations}
    assert sorted(logged) == sorted(expected)
    for step, value in expected.items():
        assert logged[step] == pytest.approx(value, rel=1e-5)


def csv_rows(path: Path) -> list[list[str]]:
    with open(path, newline="") as f:
        return list(csv.reader(f))


# ---------------------------------------------------------------- a locked store
@pytest.mark.process
def test_a_locked_store_does_not_hold_up_the_loop_and_mlflow_catches_up(
    tmp_path: Path, smoke_config: dict, capfd: pytest.CaptureFixture[str]
) -> None:
    db, out = tmp_path / "mlflow.db", tmp_path / "out"
    new_store(db)  # a fresh store (a copy of the session's initialised one)
    uri = sqlite_uri(db)
    holder: LockHolder | None = None
    while_locked: list[int] = []  # iterations that ended while another process held the store

    def lock_the_store(res) -> None:
        nonlocal holder
        if res.index == 0:
            holder = LockHolder(db)
        elif holder is not None and holder.holding:
            while_locked.append(res.index)
            if res.index == 2:
                holder.release()

    try:
        outcome = run_experiment(config_for(smoke_config, uri), out, callbacks=[lock_the_store])
    finally:
        if holder is not None:
            holder.release()
    # the loop went on (iterations 1 and 2 were tracked and their metrics queued) while the
    # store was locked; with MLflow called from the loop, iteration 1 would have waited
    assert while_locked == [1, 2]
    assert outcome.result.status == "FINISHED", outcome.result.reason
    run = mlflow_run(uri, outcome.run_id)
    assert run.info.status == "FINISHED"
    assert_every_iteration_metric_logged(uri, outcome)
    assert run.data.metrics["mean_tracking_error"] == pytest.approx(
        outcome.result.metrics.mean_tracking_error, rel=1e-5
    )
    rows = csv_rows(out / "timeseries.csv")
    assert rows[0] == list(TIMESERIES_COLUMNS)
    assert len(rows) - 1 == len(outcome.result.timeseries.rows)
    err = capfd.readouterr().err
    assert "Traceback" not in err and err.count("locked: retrying") <= 1


@pytest.mark.process
@pytest.mark.slow
def test_a_lock_past_sqlites_busy_wait_is_one_line_and_the_run_catches_up(
    tmp_path: Path, smoke_config: dict, capfd: pytest.CaptureFixture[str], monkeypatch
) -> None:
    """The lock outlasts SQLite's own 20 s busy wait: MLflow's call fails "database is
    locked" (MLflow logs an ERROR traceback for each such failure); the retry says so in one
    line, the lock is released upon that line, and everything reaches MLflow."""
    db, out = tmp_path / "mlflow.db", tmp_path / "out"
    new_store(db)  # a fresh store (a copy of the session's initialised one)
    uri = sqlite_uri(db)
    holders: list[LockHolder] = []
    lines: list[str] = []

    def warn_and_release(message: str) -> None:  # the retry line releases the lock
        lines.append(message)
        warn(message)
        if holders:
            holders[0].release()

    warn = store_module.warn
    monkeypatch.setattr(store_module, "warn", warn_and_release)

    def lock_the_store(res) -> None:
        if res.index == 0:
            holders.append(LockHolder(db))

    try:
        outcome = run_experiment(config_for(smoke_config, uri), out, callbacks=[lock_the_store])
    finally:
        for holder in holders:
            holder.release()
    assert len(holders) == 1 and not holders[0].holding
    assert len(lines) == 1 and "locked: retrying for up to" in lines[0] and uri in lines[0]
    assert outcome.result.status == "FINISHED", outcome.result.reason
    assert mlflow_run(uri, outcome.run_id).info.status == "FINISHED"
    assert_every_iteration_metric_logged(uri, outcome)
    err = capfd.readouterr().err
    assert "Traceback" not in err and "ERROR" not in err
    assert err.count("locked: retrying") == 1


class LockedStore:
    """A stand-in ``MlflowClient`` whose store is locked for its first ``locked`` calls."""

    tracking_uri = "sqlite:////stand-in/mlflow.db"

    def __init__(self, locked: int) -> None:
        self.locked, self.made = locked, []

    def set_tag(self, run_id: str, key: str, value: str) -> None:
        if self.locked > 0:
            self.locked -= 1
            raise RuntimeError("(sqlite3.OperationalError) database is locked")
        self.made.append((key, value))


def test_retries_print_one_line_per_lock_episode(capfd: pytest.CaptureFixture[str]) -> None:
    client = LockedStore(locked=3)
    retrying = RetryingClient(client, budget_s=60)
    retrying.set_tag("r", "a", "1")  # three failures, one episode
    client.locked = 2
    retrying.set_tag("r", "b", "2")  # a second episode
    retrying.set_tag("r", "c", "3")
    assert client.made == [("a", "1"), ("b", "2"), ("c", "3")]
    err = capfd.readouterr().err.splitlines()
    assert (
        err
        == [f"warning: MLflow store {LockedStore.tracking_uri} locked: retrying for up to 60 s"] * 2
    )


def test_a_store_locked_beyond_the_budget_is_given_up_and_the_rest_dropped(
    capfd: pytest.CaptureFixture[str],
) -> None:
    client = LockedStore(locked=10**6)
    errors: list[str] = []
    calls = QueuedCalls(RetryingClient(client, budget_s=0), on_error=errors.append)
    for k in range(5):
        calls.call("set_tag", "r", "k", str(k))
    assert calls.close(timeout=60)
    assert client.made == [] and calls.dropped == 5
    assert len(errors) == 1 and "MLflow store sqlite:" in errors[0]  # a StoreError's one line
    assert "locked for more than 0 s" in errors[0]
    assert capfd.readouterr().err.count("locked: retrying") == 1


def test_a_store_that_breaks_mid_run_fails_the_run_with_the_reason_and_keeps_every_row(
    tmp_path: Path, smoke_config: dict, capfd: pytest.CaptureFixture[str]
) -> None:
    db, out = tmp_path / "mlflow.db", tmp_path / "out"
    new_store(db)  # a fresh store (a copy of the session's initialised one)

    def corrupt_the_store(res) -> None:  # random bytes over the database, mid-run
        if res.index == 1:
            db.write_bytes(np.random.default_rng(0).bytes(db.stat().st_size))

    outcome = run_experiment(
        config_for(smoke_config, sqlite_uri(db)), out, callbacks=[corrupt_the_store]
    )
    assert outcome.result.status == "FAILED"
    assert "MLflow logging incomplete" in outcome.result.reason
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "FAILED" and summary["reason"] == outcome.result.reason
    assert summary["tracking_error"].startswith("MLflow logging incomplete")
    assert len(summary["iterations"]) == 3  # every iteration measured is in the summary
    assert len(csv_rows(out / "timeseries.csv")) - 1 == len(outcome.result.timeseries.rows)
    err = capfd.readouterr().err
    assert "Traceback" not in err and err.count("MLflow logging failed") == 1


# ---------------------------------------------------------------- a new store, many processes
@pytest.mark.process
def test_four_processes_creating_one_new_store_all_get_their_run(tmp_path: Path) -> None:
    uri = sqlite_uri(tmp_path / "new" / "mlflow.db")
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", CREATE_RUN, uri, str(tmp_path / f"out{k}")],
            cwd=ROOT,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for k in range(4)
    ]
    for proc in procs:
        assert proc.stdout.readline().strip() == "ready"
    for proc in procs:  # all at once
        proc.stdin.write("\n")
        proc.stdin.flush()
    results = [proc.communicate(timeout=300) for proc in procs]
    for proc, (stdout, stderr) in zip(procs, results, strict=True):
        assert proc.returncode == 0 and "Traceback" not in stderr, stderr
        assert stdout.startswith("run ")
    client = mlflow.MlflowClient(tracking_uri=uri)
    runs = client.search_runs([client.get_experiment_by_name("race").experiment_id])
    assert len(runs) == 4 and {r.info.status for r in runs} == {"FINISHED"}


# ---------------------------------------------------------------- stores that cannot be used
def corrupt_store(tmp_path: Path) -> str:
    db = tmp_path / "mlflow.db"
    db.write_bytes(np.random.default_rng(1).bytes(64 * 1024))
    return sqlite_uri(db)


@pytest.fixture
def read_only_store(tmp_path: Path):
    """A valid store whose file cannot be written (``chmod``; for root, ``chattr +i``)."""
    db = tmp_path / "ro" / "mlflow.db"
    new_store(db)
    RunTracker(tmp_path / "ro_out", "pmoloc", "setup", tracking_uri=sqlite_uri(db)).end()
    if os.geteuid() == 0:
        made = subprocess.run(["chattr", "+i", str(db)], capture_output=True).returncode == 0
    else:
        db.chmod(0o444)
        made = True
    if not made:
        pytest.skip("cannot make a file read-only here")
    yield sqlite_uri(db)
    if os.geteuid() == 0:
        subprocess.run(["chattr", "-i", str(db)], check=True)


@pytest.mark.parametrize("kind", ["unknown scheme", "corrupt file", "read-only file"])
def test_a_store_that_cannot_be_used_is_one_line_before_the_loop(
    kind: str, tmp_path: Path, smoke_config: dict, request: pytest.FixtureRequest, capfd
) -> None:
    if kind == "unknown scheme":
        uri = "foo://bar"
    elif kind == "corrupt file":
        uri = corrupt_store(tmp_path)
    else:
        uri = request.getfixturevalue("read_only_store")
    started: list[int] = []
    out = tmp_path / "out"
    with pytest.raises(StoreError) as info:
        run_experiment(config_for(smoke_config, uri), out, callbacks=[started.append])
    message = str(info.value)
    assert len(message.splitlines()) == 1 and message.startswith(f"MLflow store {uri}: ")
    assert started == [] and not (out / "timeseries.csv").exists()
    assert "Traceback" not in capfd.readouterr().err


def test_an_unwritable_output_dir_is_one_line_before_anything_is_logged(
    tmp_path: Path, smoke_config: dict
) -> None:
    (tmp_path / "file").write_text("a file, not a directory")
    out = tmp_path / "file" / "out"
    uri = sqlite_uri(tmp_path / "mlflow.db")
    with pytest.raises(OutputError) as info:
        run_experiment(config_for(smoke_config, uri), out)
    assert len(str(info.value).splitlines()) == 1 and str(out) in str(info.value)
    assert not (tmp_path / "mlflow.db").exists()  # no MLflow run was created


# ---------------------------------------------------------------- a full disk
class FullDisk:
    """A file on a disk that fills after ``lines`` writes: the next write takes half of its
    data, then the disk refuses with ``ENOSPC``."""

    def __init__(self, file, lines: int) -> None:
        self.file, self.lines = file, lines

    def write(self, data):
        if self.lines == 0:
            self.file.write(data[: len(data) // 2])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.lines -= 1
        return self.file.write(data)

    def writelines(self, lines) -> None:
        for line in lines:
            self.write(line)

    def __getattr__(self, name: str):
        return getattr(self.file, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.file.close()


def fill_disk_after(monkeypatch, lines: int) -> None:
    """Files opened by :mod:`pmoloc.results` (the timeseries) fill the disk after ``lines``
    writes each."""
    monkeypatch.setattr(
        "pmoloc.results.open",
        lambda *a, **k: FullDisk(builtins.open(*a, **k), lines),
        raising=False,
    )


def test_a_full_disk_while_streaming_keeps_every_row_and_leaves_no_half_row(
    tmp_path: Path, monkeypatch, capfd: pytest.CaptureFixture[str]
) -> None:
    fill_disk_after(monkeypatch, lines=1 + 25)  # the header and 25 rows
    path = tmp_path / "timeseries.csv"
    series = Timeseries(path)
    ctrl = IlmpcController(IlmpcConfig(u_min=0, u_max=120, x_min=0, x_max=130))
    loop = LoopConfig(num_init_samples=20, init_high=120.0)
    segments = Steps([40, 80], 1.0).segments(0.1)
    res = run_closed_loop(
        SoftActuatorSim(ACTUATORS["A"], seed=0), ctrl, segments, loop, series=series
    )
    assert len(res.timeseries.rows) == 20 + 20 and len(res.iterations) == 2  # the loop went on
    assert res.status == "FAILED" and "No space left on device" in res.reason
    assert str(path) in res.reason and "after 25 rows" in res.reason
    text = path.read_text()
    assert text.endswith("\n")
    rows = list(csv.reader(text.splitlines()))
    assert rows[0] == list(TIMESERIES_COLUMNS) and len(rows) == 1 + 25
    assert all(len(row) == len(TIMESERIES_COLUMNS) for row in rows)
    first = np.array(rows[1:], dtype=float)
    np.testing.assert_allclose(first, np.array(res.timeseries.rows[:25]), rtol=1e-5)
    series.close()  # again: never raises
    assert capfd.readouterr().err.count("streaming stopped") == 1


def test_a_full_disk_during_a_run_keeps_the_result_and_marks_the_run(
    tmp_path: Path, smoke_config: dict, monkeypatch
) -> None:
    fill_disk_after(monkeypatch, lines=1 + 30)  # the CSV, streamed and rewritten at the end
    db, out = tmp_path / "mlflow.db", tmp_path / "out"
    new_store(db)  # a fresh store (a copy of the session's initialised one)
    outcome = run_experiment(config_for(smoke_config, sqlite_uri(db)), out)
    assert len(outcome.result.iterations) == 3  # the run went on to the end
    assert outcome.result.status == "FAILED" and "No space left" in outcome.result.reason
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "FAILED" and "timeseries.csv" in summary["timeseries_error"]
    assert len(summary["iterations"]) == 3
    assert len(csv_rows(out / "timeseries.csv")) == 1 + 30  # whole rows only
    run = mlflow_run(sqlite_uri(db), outcome.run_id)
    assert run.info.status == "FAILED" and "No space left" in run.data.tags["failure_reason"]
    assert "timeseries_error" in run.data.tags
    assert_every_iteration_metric_logged(sqlite_uri(db), outcome)


def disk_full_at_savefig(monkeypatch) -> None:
    def savefig(self, fname, *args, **kwargs):
        Path(fname).write_bytes(b"\x89PNG half an image")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(fname))

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)


def plotting_error(monkeypatch) -> None:
    def figure_of(*args, **kwargs):
        raise ValueError("x and y must have same first dimension")

    monkeypatch.setattr("pmoloc.runner.figure_of", figure_of)


@pytest.mark.parametrize("fault", [disk_full_at_savefig, plotting_error])
def test_a_figure_that_fails_does_not_fail_a_finished_run(
    fault, tmp_path: Path, smoke_config: dict, monkeypatch, capfd: pytest.CaptureFixture[str]
) -> None:
    fault(monkeypatch)
    db, out = tmp_path / "mlflow.db", tmp_path / "out"
    new_store(db)  # a fresh store (a copy of the session's initialised one)
    outcome = run_experiment(config_for(smoke_config, sqlite_uri(db)), out)
    assert outcome.result.status == "FINISHED", outcome.result.reason
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "FINISHED" and "tracking.png" in summary["figure_error"]
    assert not (out / "tracking.png").exists()  # no half-written image
    run = mlflow_run(sqlite_uri(db), outcome.run_id)
    assert run.info.status == "FINISHED" and "tracking.png" in run.data.tags["figure_error"]
    assert "mean_tracking_error" in run.data.metrics
    err = capfd.readouterr().err
    assert "Traceback" not in err
    assert [line for line in err.splitlines() if "tracking.png" in line] == [
        f"warning: {run.data.tags['figure_error']}"
    ]


def test_summary_json_that_cannot_be_written_still_ends_the_run_with_the_reason(
    tmp_path: Path, smoke_config: dict, monkeypatch
) -> None:
    from pmoloc.tracking import tracker as tracking

    write_text = tracking.write_text_atomic

    def full_for_the_summary(path, text):  # summary.json is written whole, through a rename
        if Path(path).name == "summary.json":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return write_text(path, text)

    monkeypatch.setattr(tracking, "write_text_atomic", full_for_the_summary)
    db, out = tmp_path / "mlflow.db", tmp_path / "out"
    new_store(db)  # a fresh store (a copy of the session's initialised one)
    outcome = run_experiment(config_for(smoke_config, sqlite_uri(db)), out)
    assert outcome.result.status == "FAILED" and "summary.json" in outcome.result.reason
    run = mlflow_run(sqlite_uri(db), outcome.run_id)
    assert run.info.status == "FAILED" and "No space left" in run.data.tags["summary_error"]
    assert "mean_tracking_error" in run.data.metrics  # the measurements reached MLflow
    assert_every_iteration_metric_logged(sqlite_uri(db), outcome)
    assert len(csv_rows(out / "timeseries.csv")) - 1 == len(outcome.result.timeseries.rows)


# ---------------------------------------------------------------- a second Ctrl-C
def test_a_second_ctrl_c_while_saving_is_absorbed_and_the_run_is_killed_with_its_summary(
    tmp_path: Path, smoke_config: dict, monkeypatch, capfd: pytest.CaptureFixture[str]
) -> None:
    def first_ctrl_c(res) -> None:  # during the loop, after iteration 1
        if res.index == 1:
            os.kill(os.getpid(), signal.SIGINT)

    save = RunTracker.save

    def second_ctrl_c(self, *args, **kwargs):  # while the results are being saved
        os.kill(os.getpid(), signal.SIGINT)
        return save(self, *args, **kwargs)

    monkeypatch.setattr(RunTracker, "save", second_ctrl_c)
    db, out = tmp_path / "mlflow.db", tmp_path / "out"
    new_store(db)  # a fresh store (a copy of the session's initialised one)
    outcome = run_experiment(config_for(smoke_config, sqlite_uri(db)), out, [first_ctrl_c])
    assert outcome.result.status == "KILLED"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "KILLED" and len(summary["iterations"]) == 2
    assert mlflow_run(sqlite_uri(db), outcome.run_id).info.status == "KILLED"
    assert (out / "tracking.png").is_file()  # saving went on to the end
    err = capfd.readouterr().err
    assert "SIGINT received while saving the results: finishing that first" in err
    assert "Traceback" not in err


def test_a_ctrl_c_while_a_finished_run_saves_keeps_it_finished_and_says_so(
    tmp_path: Path, smoke_config: dict, monkeypatch, capfd: pytest.CaptureFixture[str]
) -> None:
    """The run is complete when the signal arrives: it stays FINISHED, everything is saved,
    and the outcome names the signal (``run.py`` then exits 130 and a sweep stops)."""
    save = RunTracker.save

    def ctrl_c(self, *args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)
        return save(self, *args, **kwargs)

    monkeypatch.setattr(RunTracker, "save", ctrl_c)
    db, out = tmp_path / "mlflow.db", tmp_path / "out"
    new_store(db)  # a fresh store (a copy of the session's initialised one)
    outcome = run_experiment(config_for(smoke_config, sqlite_uri(db)), out)
    assert outcome.result.status == "FINISHED" and outcome.interrupted == "SIGINT"
    assert json.loads((out / "summary.json").read_text())["status"] == "FINISHED"
    assert mlflow_run(sqlite_uri(db), outcome.run_id).info.status == "FINISHED"
    assert (out / "tracking.png").is_file()  # the saving went on to the end
    assert "Traceback" not in capfd.readouterr().err


class ClosingPlant(SoftActuatorSim):
    """The simulator receiving a Ctrl-C while it closes (venting, on a rig)."""

    def __init__(self) -> None:
        super().__init__(ACTUATORS["A"], seed=0)
        self.closed = False

    def close(self) -> None:
        os.kill(os.getpid(), signal.SIGINT)
        self.closed = True


def test_a_ctrl_c_while_the_plant_closes_does_not_cut_the_close_short(tmp_path: Path) -> None:
    plant = ClosingPlant()
    series = Timeseries(tmp_path / "timeseries.csv")
    ctrl = IlmpcController(IlmpcConfig(u_min=0, u_max=120, x_min=0, x_max=130))
    loop = LoopConfig(num_init_samples=10, init_high=120.0)
    res = run_closed_loop(plant, ctrl, Steps([40], 1.0).segments(0.1), loop, series=series)
    assert plant.closed and res.status == "FINISHED"
    assert len(csv_rows(tmp_path / "timeseries.csv")) == 1 + 20


# ---------------------------------------------------------------- what is logged
@pytest.fixture(scope="module")
def shared_store(tmp_path_factory: pytest.TempPathFactory) -> str:
    return new_store(tmp_path_factory.mktemp("store") / "mlflow.db")


def test_infinite_and_undefined_metrics_are_not_logged(tmp_path: Path, shared_store: str) -> None:
    tracker = RunTracker(tmp_path, "metrics", "non-finite", tracking_uri=shared_store)
    tracker.log_metrics(
        {
            "inf": float("inf"),
            "minus_inf": -float("inf"),
            "nan": float("nan"),
            "undefined": None,
            "finite": 1.25,
        }
    )
    tracker.end()
    logged = mlflow_run(shared_store, tracker.run_id).data.metrics
    assert set(logged) == {"finite", "nan"}  # not inf as 1.8e308; NaN is kept as NaN
    assert logged["finite"] == 1.25 and np.isnan(logged["nan"])


def test_a_figure_is_drawn_once_and_logged_as_the_saved_file(
    tmp_path: Path, shared_store: str, monkeypatch
) -> None:
    import matplotlib.pyplot as plt

    drawn: list[str] = []
    savefig = matplotlib.figure.Figure.savefig

    def counting(self, fname, *args, **kwargs):
        drawn.append(str(fname))
        return savefig(self, fname, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", counting)
    tracker = RunTracker(tmp_path / "out", "figures", "once", tracking_uri=shared_store)
    fig = plt.figure()
    fig.gca().plot([0, 1], [1, 0])
    tracker.log_figure(fig, "line.png")
    plt.close(fig)
    tracker.end()
    assert drawn == [str(tmp_path / "out" / "line.png")]
    logged = mlflow.artifacts.download_artifacts(
        run_id=tracker.run_id,
        artifact_path="line.png",
        dst_path=str(tmp_path / "dl"),
        tracking_uri=shared_store,
    )
    assert Path(logged).read_bytes() == (tmp_path / "out" / "line.png").read_bytes()
