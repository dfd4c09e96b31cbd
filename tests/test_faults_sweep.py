"""Faults of sweeps and bad values: real ``python run.py`` subprocesses, real Hydra
multiruns (the sequential and the joblib launcher), real signals, a temporary SQLite store.

* a sweep with an invalid job (``controller.sigma_c=0.1,-1,0.3``) runs every job: the invalid
  one is a FAILED child run with its reason, the parent FAILED with the counts, the aggregate
  covers the two that finished, the exit status is 1 after the last job, with one summary line;
* SIGTERM to a sequential multirun, SIGINT to a joblib one: exit 130, the parent and the
  running children KILLED, no run left RUNNING, no traceback;
* a bad value is refused before anything is logged: exit 2, one line naming the key, no store;
* zero-size steps and a reference at 0°: ``null`` step metrics, finite relative errors, strict
  JSON.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from shared import describe, new_store, run_in_process
from test_run_cli import ROOT, Cli, controller_module, run_cli

from pmoloc.integrations.hydra_callbacks import SweepSummary
from pmoloc.integrations.sweep_job import JOB_TAG
from pmoloc.plants.datasets import MAX_BYTES, DatasetError, load_dataset
from pmoloc.tracking.paths import is_claimed
from pmoloc.tracking.provenance import COMMAND_ENV

SIGMA_SWEEP = ("-m", "controller.sigma_c=0.1,-1,0.3", "smoke=true")


def parent_and_children(cli: Cli) -> tuple:
    runs = cli.runs()
    (parent,) = [r for r in runs if r.data.tags.get("sweep") == "true"]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    return parent, sorted(children, key=lambda r: int(r.data.tags[JOB_TAG]))


def clean_env() -> dict[str, str]:
    """This environment without a tracking URI or Hydra's full tracebacks."""
    drop = ("MLFLOW_TRACKING_URI", "HYDRA_FULL_ERROR")
    return {k: v for k, v in os.environ.items() if k not in drop}


def stderr_lines(cli: Cli) -> list[str]:
    return [line for line in cli.proc.stderr.splitlines() if line.strip()]


def run_here(tmp: Path, *args: str, out_key: str = "hydra.run.dir", store: bool = True) -> Cli:
    """``python run.py *args`` as :func:`run_cli` gives it (a fresh store unless ``store`` is
    false), run by ``run.py``'s entry function in this process: for a test of what a run or a
    sequential sweep computes and reports (its exit status, lines, store and files), not of
    what a process boundary does (signals, another launcher's workers, an interpreter's
    exit)."""
    if store:
        new_store(tmp / "mlflow.db", cwd=ROOT)
    return run_in_process(tmp, *args, out_key=out_key)


# ---------------------------------------------------------------- a sweep with a bad job
@pytest.fixture(scope="module", params=["basic", pytest.param("joblib", marks=pytest.mark.slow)])
def bad_job_sweep(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """The sweep with an invalid job, once a module for each launcher: the sequential one runs
    its jobs in the process that launched them, so ``run.py``'s entry function runs it here;
    the joblib one starts its workers from a real ``python run.py``."""
    tmp = tmp_path_factory.mktemp(f"sweep-{request.param}")
    if request.param == "basic":
        return run_here(tmp, *SIGMA_SWEEP, out_key="hydra.sweep.dir")
    joblib = ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"]
    return run_cli(tmp, *SIGMA_SWEEP, *joblib, out_key="hydra.sweep.dir")


@pytest.mark.process
def test_an_invalid_job_is_a_failed_child_and_the_sweep_goes_on(bad_job_sweep: Cli) -> None:
    cli = bad_job_sweep
    assert cli.proc.returncode == 1, describe(cli)
    parent, children = parent_and_children(cli)
    assert [r.data.tags[JOB_TAG] for r in children] == ["0", "1", "2"]
    assert [r.info.status for r in children] == ["FINISHED", "FAILED", "FINISHED"]
    bad = children[1]
    assert bad.data.params == {}  # refused before anything was logged
    assert "controller.sigma_c" in bad.data.tags["failure_reason"]
    assert bad.data.tags["pmoloc.overrides"].startswith("controller.sigma_c=-1")
    assert bad.info.run_name.startswith("controller.sigma_c=-1")
    assert bad.data.tags["command"].startswith("python ")  # the code identity, as every run
    assert (cli.out / "2" / "summary.json").is_file()  # the job after the bad one ran
    assert parent.info.status == "FAILED"
    metrics = parent.data.metrics
    assert (metrics["jobs"], metrics["jobs_finished"], metrics["jobs_failed"]) == (3, 2, 1)
    assert metrics["jobs_killed"] == 0
    assert parent.data.tags["sweep_summary"] in parent.data.tags["failure_reason"]
    summary = [line for line in stderr_lines(cli) if "jobs finished" in line]
    assert len(summary) == 1, describe(cli)
    assert re.fullmatch(
        r"2 of 3 jobs finished, 1 failed: job 1 controller\.sigma_c=-1 smoke=True: "
        r"config error: controller\.sigma_c: .*",
        summary[0],
    ), summary
    assert "Traceback" not in cli.proc.stderr


@pytest.mark.process
def test_the_aggregate_covers_the_jobs_that_finished(bad_job_sweep: Cli, tmp_path: Path) -> None:
    parent, _ = parent_and_children(bad_job_sweep)
    assert "aggregate_error" not in parent.data.tags
    client = bad_job_sweep.client()
    got = Path(client.download_artifacts(parent.info.run_id, "aggregate.csv", str(tmp_path)))
    rows = {r["group"]: r for r in csv.DictReader(io.StringIO(got.read_text()))}
    n = {
        g.split()[0]: (r["runs"], r["failed"], r["mean_tracking_error.n"]) for g, r in rows.items()
    }
    assert n == {
        "controller.sigma_c=0.1": ("1", "0", "1"),
        "controller.sigma_c=0.3": ("1", "0", "1"),
        "controller.sigma_c=-1": ("1", "1", "0"),  # counted, not averaged
    }


#: a controller whose valve sticks at its first decision (a rig's failure)
BOOM = controller_module(
    "Boom",
    imports="from pmoloc.errors import PlantFault",
    act='raise PlantFault("valve stuck at 40 kPa")',
)


@pytest.mark.process  # a multirun, if in this process: make test-fast leaves those out
def test_a_failed_run_is_a_failed_child_and_the_sweep_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run that fails on the plant (not a config error) ends FAILED, the next job runs (a
    sequential sweep: its jobs run in the launching process, here)."""
    (tmp_path / "boom.py").write_text(BOOM)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "boom", raising=False)  # this test's module, imported anew
    command = os.environ.get(COMMAND_ENV)
    try:
        cli = run_here(
            tmp_path,
            "-m",
            "controller._target_=boom.Boom,pmoloc.config.builders.pmoloc.build_pmoloc",
            "smoke=true",
            out_key="hydra.sweep.dir",
        )
    finally:
        sys.modules.pop("boom", None)
    assert cli.proc.returncode == 1, describe(cli)
    parent, children = parent_and_children(cli)
    assert [r.info.status for r in children] == ["FAILED", "FINISHED"]
    assert "valve stuck" in children[0].data.tags["failure_reason"]
    assert children[0].data.params  # this one had started: its config was logged
    assert parent.info.status == "FAILED" and parent.data.metrics["jobs_failed"] == 1
    (line,) = [ln for ln in stderr_lines(cli) if "jobs finished" in ln]
    assert line.startswith("1 of 2 jobs finished, 1 failed: job 0 controller._target_=boom.Boom")
    assert "PlantFault: valve stuck at 40 kPa" in line
    # the sweep ran in this process, which goes on as if its process had exited: the
    # directory is claimed no more, no command line is left for workers, and the next command
    # line's status is its own (a key Hydra cannot compose: 2, not the failed sweep's 1)
    assert not is_claimed(cli.out) and os.environ.get(COMMAND_ENV) == command
    assert run_here(tmp_path / "next", "nosuch=1", store=False).proc.returncode == 2


def test_the_summary_line_names_every_failed_job() -> None:
    failed = [("1", "a=1", "config error: a: bad"), ("3", "a=3", "PlantFault: x")]
    s = SweepSummary("FAILED", jobs=4, finished=2, failed=failed)
    assert s.line() == (
        "2 of 4 jobs finished, 2 failed: job 1 a=1: config error: a: bad; job 3 a=3: PlantFault: x"
    )
    assert SweepSummary("FINISHED", jobs=2, finished=2).line() == "2 of 2 jobs finished"
    killed = SweepSummary("KILLED", jobs=2, finished=1, killed=1).line()
    assert killed == "sweep killed: 1 of 2 jobs finished, 1 killed"


# ---------------------------------------------------------------- signals
def start(tmp: Path, *args: str) -> tuple[subprocess.Popen, Path, Path]:
    """``run.py`` in the background, with SIGINT at its default (a shell's background job
    would inherit it ignored); stdout and stderr to files."""
    out, err = tmp / "stdout", tmp / "stderr"
    new_store(tmp / "mlflow.db", cwd=ROOT)
    with open(out, "w") as fo, open(err, "w") as fe:
        proc = subprocess.Popen(
            [
                sys.executable,
                "run.py",
                *args,
                f"mlflow.tracking_uri=sqlite:///{tmp / 'mlflow.db'}",
                f"hydra.sweep.dir={tmp / 'out'}",
            ],
            cwd=ROOT,
            env=clean_env(),
            stdout=fo,
            stderr=fe,
            text=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
    return proc, out, err


def signal_when_a_job_runs(tmp: Path, signum: int, *args: str) -> Cli:
    """Start a multirun, send ``signum`` once a job has printed its first iteration, wait."""
    proc, out, err = start(tmp, *args)
    row = re.compile(r"^\[job \d+\] +0 ", re.MULTILINE)
    deadline = time.monotonic() + 300
    while not row.search(out.read_text()) and proc.poll() is None:
        assert time.monotonic() < deadline, err.read_text()
        time.sleep(0.1)
    proc.send_signal(signum)
    proc.wait(timeout=300)
    done = subprocess.CompletedProcess(proc.args, proc.returncode, out.read_text(), err.read_text())
    return Cli(done, tmp, tmp / "mlflow.db", tmp / "out")


def check_killed(cli: Cli) -> None:
    assert cli.proc.returncode == 130, describe(cli)
    parent, children = parent_and_children(cli)
    assert parent.info.status == "KILLED", describe(cli)
    assert [r for r in cli.runs() if r.info.status == "RUNNING"] == []
    assert children and "KILLED" in {r.info.status for r in children}
    assert parent.data.metrics["jobs_killed"] >= 1
    assert "Traceback" not in cli.proc.stderr, describe(cli)
    assert [ln for ln in stderr_lines(cli) if ln.startswith("sweep killed: ")], describe(cli)


#: jobs of 8 iterations (a smoke run's 3 can end before the signal lands: a signal that arrives
#: while a finished run saves its results is absorbed, and the run stays FINISHED)
LONGER_JOBS = (
    "-m",
    "seed=0,1,2",
    "reference.num_steps=8",
    "reference.step_duration_s=2",
    "loop.num_init_samples=40",
    "controller.model.first_iters=20",
)


@pytest.mark.process
def test_sigterm_to_a_sequential_multirun_kills_the_sweep(tmp_path: Path) -> None:
    cli = signal_when_a_job_runs(tmp_path, signal.SIGTERM, *LONGER_JOBS)
    check_killed(cli)
    _, children = parent_and_children(cli)
    assert len(children) == 1  # the sweep stopped: job 1 never started
    assert "SIGTERM" in children[0].data.tags["failure_reason"]


@pytest.mark.slow
@pytest.mark.process
def test_sigint_to_a_joblib_multirun_kills_the_sweep(tmp_path: Path) -> None:
    cli = signal_when_a_job_runs(
        tmp_path, signal.SIGINT, *LONGER_JOBS, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2"
    )
    check_killed(cli)


# ---------------------------------------------------------------- bad values
BAD_VALUES = [
    (("controller.sigma_c=inf",), "controller.sigma_c"),
    (("controller.error_gain=inf",), "controller.error_gain"),
    (("controller.virtual_limit=inf",), "controller.virtual_limit"),
    (("controller.resolution=inf",), "controller.resolution"),
    (("controller.sigma_c=nan",), "controller.sigma_c"),
    (("actuator.physics.tau_valve=-inf",), "actuator.physics.tau_valve"),
    (("controller.num_candidates=1e7",), "controller.num_candidates"),
    (("plant.block_angle=-50",), "plant.block_angle"),
    (("smoke=no",), "smoke"),
    (("smoke=true", "reference.num_steps=abc"), "reference.num_steps"),
    (("smoke=true", "reference.num_steps=2.5"), "reference.num_steps"),
    (("plant=gp_surrogate", "plant.dataset=/dev/zero"), "plant.dataset"),
]


@pytest.fixture(scope="module")
def refused(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, ...], Cli]:
    """Every bad value's ``run.py``, through its entry function in this process (each is
    refused before a run starts: nothing a process boundary would change)."""
    return {args: run_in_process(tmp_path_factory.mktemp("bad"), *args) for args, _ in BAD_VALUES}


@pytest.mark.parametrize(("args", "key"), [pytest.param(*v, id=" ".join(v[0])) for v in BAD_VALUES])
def test_a_bad_value_is_refused_before_anything_is_logged(refused, args, key) -> None:
    cli = refused[args]
    assert cli.proc.returncode == 2, describe(cli)
    lines = stderr_lines(cli)
    assert len(lines) == 1, describe(cli)
    assert lines[0].startswith(f"config error: {key}: "), lines
    assert not cli.db.exists(), "the store was touched"
    assert not (cli.out / "summary.json").exists()


def test_an_unknown_sweep_is_an_error_naming_the_sweeps(tmp_path: Path) -> None:
    # refused before a job starts: run.py's entry function, in this process
    cli = run_here(
        tmp_path, "-m", "sweep=nosuch", "smoke=true", out_key="hydra.sweep.dir", store=False
    )
    assert cli.proc.returncode == 2, describe(cli)  # a config Hydra cannot compose: a bad value
    err = cli.proc.stderr
    assert "Could not find 'sweep/nosuch'" in err
    assert all(name in err for name in ("sigma_c", "lambda", "candidates", "fabrication"))
    assert "Traceback" not in err
    assert not cli.db.exists()


@pytest.mark.parametrize("kind", ["device", "fifo", "directory", "too large"])
def test_a_dataset_must_be_a_regular_file_of_at_most_the_limit(kind: str, tmp_path: Path) -> None:
    path = {"device": Path("/dev/zero"), "directory": tmp_path}.get(kind, tmp_path / "D1.csv")
    if kind == "fifo":
        os.mkfifo(path)  # a reader would block for ever
    elif kind == "too large":
        with open(path, "wb") as f:
            f.truncate(MAX_BYTES + 1)  # sparse: no disk used
    with pytest.raises(DatasetError) as excinfo:
        load_dataset(path)
    words = "MiB" if kind == "too large" else "expected a regular file"
    assert words in str(excinfo.value) and str(path) in str(excinfo.value)


# ---------------------------------------------------------------- undefined metrics
def strict(text: str) -> dict:
    def refuse(constant: str) -> None:
        raise ValueError(f"not strict JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


def test_zero_size_steps_are_null_and_a_zero_reference_is_finite(tmp_path: Path) -> None:
    """60°, then 0°, then 0° again: the third step is zero-size (null rise, settling and
    overshoot, in the run's metrics too: it is the final step) and 0° references have finite
    relative errors (e / 1°), in summary.json (strict JSON) and MLflow (what a run computes:
    ``run.py``'s entry function, in this process)."""
    cli = run_here(tmp_path, "smoke=true", "reference=steps", "reference.values=[60,0,0]")
    assert cli.proc.returncode == 0, describe(cli)
    summary = strict((cli.out / "summary.json").read_text())
    first, _, zero = summary["iterations"]
    assert first["overshoot_pct"] is not None and first["rise_time_s"] is not None
    assert (zero["rise_time_s"], zero["settling_time_s"], zero["overshoot_pct"]) == (None,) * 3
    assert (summary["rise_time_s"], summary["settling_time_s"], summary["overshoot_pct"]) == (
        None,
        None,
        None,
    )
    for it in summary["iterations"][1:]:  # references at 0°: e / 1°
        assert it["relative_error"] == pytest.approx(it["tracking_error"] / 1.0)
    (run,) = cli.runs()
    history = cli.client().get_metric_history(run.info.run_id, "relative_error")
    assert all(math.isfinite(m.value) and m.value < 1e6 for m in history)
    assert "overshoot" in cli.proc.stdout  # the console summary prints undefined as nan
