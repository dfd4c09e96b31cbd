"""A shared MLflow tracking server: a real ``mlflow server`` process, started by the
test exactly as ``make server`` starts it (the command of ``make -n server``) on a free loopback
port, with a SQLite backend and proxied artifacts in a temporary directory.

* a joblib multirun of 4 smoke jobs with ``mlflow.tracking_uri=http://127.0.0.1:<port>`` lands
  completely: the parent and its 4 children FINISHED, every iteration's metrics, the artifacts
  downloadable through the server (identical to the job's files) and stored under the server's
  artifact root;
* a figure run (``python -m experiments fig9d smoke=true seeds=2``, ``MLFLOW_TRACKING_URI`` set)
  lands completely;
* a server stopped (SIGTERM) mid-sweep and started again on the same port and backend a few
  seconds later loses nothing: MLflow's HTTP client retries a refused connection
  (``MLFLOW_HTTP_REQUEST_MAX_RETRIES`` = 7, backoff factor 2: about 244 s in all; see the
  README, "A shared tracking server").

Start-up takes several seconds: no durations are asserted. The backend is a copy of the
session's initialised empty store (``shared.new_store``, the schema MLflow's migrations would
create), so a start does not migrate; the multirun and the figure run share one server (each
checks only its own experiment), the restart test has its own.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import mlflow
import pytest
from shared import new_store
from test_run_cli import ARTIFACTS, ROOT

#: smoke runs have 3 iterations
SMOKE_ITERATIONS = 3
#: metrics logged once per iteration (step = the iteration)
PER_ITERATION = ("tracking_error", "relative_error", "num_data", "iteration_model_time_s")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_variables() -> set[str]:
    """The environment's variables a make running this suite set: its own and those of its
    command line (``NAME=value`` words of ``MAKEFLAGS``)."""
    flags = os.environ.get("MAKEFLAGS", "")
    return {"MAKEFLAGS", "MFLAGS", "MAKELEVEL", *re.findall(r"(?:^|\s)([A-Za-z_]\w*)=", flags)}


def make_command(target: str = "server", **variables: str) -> list[str]:
    """The command ``make <target> VAR=value ...`` runs (from ``make -n``): ``env VAR=value
    .../mlflow server|ui ...``."""
    variables.setdefault("VENV", str(Path(sys.executable).parents[1]))  # this test's venv
    args = [f"{k}={v}" for k, v in variables.items()]
    # without the variables of a make that runs this suite: `make test ARGS=...` passes them
    # on in MAKEFLAGS and exports each one to its commands' environment, where this make would
    # read them (pytest's ARGS on the server's command line)
    env = {k: v for k, v in os.environ.items() if k not in make_variables()}
    text = subprocess.run(
        ["make", "-n", "--no-print-directory", target, *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    lines = text.replace("\\\n", " ").splitlines()
    (line,) = [ln for ln in lines if f"mlflow {target}" in ln]
    return shlex.split(line)


def make_server_command(**variables: str) -> list[str]:
    """The command ``make server VAR=value ...`` runs."""
    return make_command("server", **variables)


def mlflow_options(cmd: list[str]) -> tuple[dict[str, str], dict[str, str]]:
    """The environment ``env`` sets and the ``--option value`` pairs of an mlflow command."""
    assert cmd[0] == "env", cmd
    start = next(i for i, word in enumerate(cmd) if word.endswith("/mlflow"))
    env = dict(word.split("=", 1) for word in cmd[1:start])
    rest = cmd[start + 2 :]
    return env, {rest[i]: rest[i + 1] for i in range(len(rest) - 1) if rest[i].startswith("--")}


def session_processes(sid: int) -> list[str]:
    """The command lines of the live processes of session ``sid`` (from ``/proc``)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[3]) == sid and fields[0] != "Z":
                out.append((stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode())
        except (OSError, IndexError, ValueError):
            continue
    return out


class Server:
    """A real ``mlflow server`` on ``127.0.0.1:<port>``, its log in ``<tmp>/server.log``."""

    def __init__(self, tmp: Path, port: int | None = None, workers: int = 1) -> None:
        self.tmp, self.port = tmp, port or free_port()
        # an empty store with MLflow's schema, its Default experiment where a server puts it
        self.backend = new_store(tmp / "server.db", artifact_root="mlflow-artifacts:/")
        self.artifacts = tmp / "server-artifacts"
        self.uri = f"http://127.0.0.1:{self.port}"
        self.cmd = make_server_command(
            PORT=str(self.port),
            BACKEND=self.backend,
            ARTIFACTS=str(self.artifacts),
            WORKERS=str(workers),
        )
        self.proc: subprocess.Popen | None = None
        self.starts = 0

    def start(self, timeout: float = 180.0) -> None:
        """Start it and wait until ``/health`` answers."""
        self.starts += 1
        with open(self.tmp / "server.log", "a") as log:
            self.proc = subprocess.Popen(
                self.cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )
        deadline = time.monotonic() + timeout
        while True:
            assert self.proc.poll() is None, f"mlflow server exited:\n{self.log()}"
            assert time.monotonic() < deadline, f"mlflow server not up:\n{self.log()}"
            try:
                with urllib.request.urlopen(f"{self.uri}/health", timeout=2) as r:
                    if r.status == 200:
                        return
            except OSError:
                pass
            time.sleep(0.25)

    def stop(self, signum: int = signal.SIGTERM, timeout: float = 60.0) -> None:
        """``signum`` to the server (it stops its workers), then wait; SIGKILL to its process
        group if it has not exited in ``timeout`` s."""
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signum)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)
        finally:
            try:  # any worker left behind
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def log(self) -> str:
        path = self.tmp / "server.log"
        return path.read_text()[-5000:] if path.exists() else ""

    def client(self) -> mlflow.MlflowClient:
        return mlflow.MlflowClient(self.uri)

    def runs(self, experiment: str) -> list:
        """The runs of experiment ``experiment`` (none if it does not exist yet)."""
        client = self.client()
        exp = client.get_experiment_by_name(experiment)
        return client.search_runs([exp.experiment_id]) if exp is not None else []


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory):
    """A server with ``make server``'s 4 worker processes, shared by the tests of this module
    that log to it: each logs to an experiment of its own and checks only that one."""
    srv = Server(tmp_path_factory.mktemp("server"), workers=4)
    srv.start()
    yield srv
    srv.stop()


def env_without_uri(**extra: str) -> dict[str, str]:
    drop = ("MLFLOW_TRACKING_URI", "HYDRA_FULL_ERROR")
    return {**{k: v for k, v in os.environ.items() if k not in drop}, **extra}


def run_py(tmp: Path, uri: str, *args: str, **popen) -> subprocess.Popen:
    """``run.py`` into the server, in the background; stdout/stderr in ``<tmp>/run.out|err``."""
    with open(tmp / "run.out", "w") as fo, open(tmp / "run.err", "w") as fe:
        return subprocess.Popen(
            [
                sys.executable,
                "run.py",
                *args,
                f"mlflow.tracking_uri={uri}",
                f"hydra.sweep.dir={tmp / 'sweep'}",
            ],
            cwd=ROOT,
            env=env_without_uri(),
            stdout=fo,
            stderr=fe,
            text=True,
            **popen,
        )


def describe(tmp: Path, srv: Server, rc: int | None) -> str:
    out = {n: (tmp / n).read_text() if (tmp / n).exists() else "" for n in ("run.out", "run.err")}
    return (
        f"exit {rc}\n--- stdout\n{out['run.out'][-3000:]}\n--- stderr\n"
        f"{out['run.err'][-5000:]}\n--- server\n{srv.log()}"
    )


def check_sweep_landed(
    srv: Server, sweep_dir: Path, jobs: int, tmp: Path, experiment: str = "runs"
) -> None:
    """The parent and ``jobs`` children in ``experiment`` FINISHED, every iteration's metrics,
    the artifacts downloadable through the server and identical to the job's files."""
    client = srv.client()
    runs = srv.runs(experiment)
    (parent,) = [r for r in runs if r.data.tags.get("sweep") == "true"]
    assert parent.info.status == "FINISHED", parent.data.tags
    assert parent.data.metrics["jobs"] == jobs and parent.data.metrics["jobs_finished"] == jobs
    assert "aggregate_error" not in parent.data.tags
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    assert len(children) == jobs and len(runs) == jobs + 1
    assert sorted(r.data.tags["pmoloc.job"] for r in children) == [str(i) for i in range(jobs)]
    assert {r.info.status for r in children} == {"FINISHED"}
    for run in children:
        check_run_landed(client, run, sweep_dir / run.data.tags["pmoloc.job"], tmp)
    # the parent's aggregate too, through the server
    agg = Path(client.download_artifacts(parent.info.run_id, "aggregate.csv", str(tmp)))
    (row,) = csv.DictReader(io.StringIO(agg.read_text()))  # one group: the seeds differ only
    assert (row["runs"], row["failed"], row["mean_tracking_error.n"]) == (str(jobs), "0", str(jobs))


def check_run_landed(client: mlflow.MlflowClient, run, out_dir: Path, tmp: Path) -> None:
    run_id = run.info.run_id
    assert run.info.artifact_uri.startswith("mlflow-artifacts:"), run.info.artifact_uri  # proxied
    summary = json.loads((out_dir / "summary.json").read_text())
    iterations = len(summary["iterations"])
    assert iterations == SMOKE_ITERATIONS
    for name in PER_ITERATION:
        history = client.get_metric_history(run_id, name)
        assert sorted(m.step for m in history) == list(range(iterations)), (run_id, name)
    logged = run.data.metrics["mean_tracking_error"]  # 6 significant digits (METRIC_DIGITS)
    assert logged == pytest.approx(summary["mean_tracking_error"], rel=1e-5)
    assert ARTIFACTS <= {a.path for a in client.list_artifacts(run_id)}
    dst = tmp / "downloads" / run_id
    dst.mkdir(parents=True)
    for name in ("summary.json", "timeseries.csv", "tracking.png"):
        got = Path(client.download_artifacts(run_id, name, str(dst)))
        assert got.read_bytes() == (out_dir / name).read_bytes(), name


def test_make_server_defaults_and_variables() -> None:
    """``make server``: loopback, SQLite ``mlflow-server.db`` and ``mlartifacts-server/`` at the
    project root by default, proxied artifacts; PORT, BACKEND, ARTIFACTS, HOST, WORKERS."""
    cmd = make_server_command()
    env, opt = mlflow_options(cmd)
    assert env == {"MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}  # no huey job consumers
    assert (opt["--host"], opt["--port"], opt["--workers"]) == ("127.0.0.1", "5000", "1")
    assert opt["--backend-store-uri"] == f"sqlite:///{ROOT / 'mlflow-server.db'}"
    assert opt["--artifacts-destination"] == str(ROOT / "mlartifacts-server")
    assert "--serve-artifacts" in cmd
    pg = "postgresql://pmoloc@db.lab:5432/mlflow"
    cmd = make_server_command(PORT="5005", BACKEND=pg, ARTIFACTS="/srv/a", HOST="0.0.0.0")
    opt = mlflow_options(cmd)[1]
    assert (
        opt["--port"],
        opt["--backend-store-uri"],
        opt["--artifacts-destination"],
        opt["--host"],
    ) == ("5005", pg, "/srv/a", "0.0.0.0")
    ignored = subprocess.run(
        ["git", "check-ignore", "mlflow-server.db", "mlartifacts-server/x"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert ignored.stdout.split() == ["mlflow-server.db", "mlartifacts-server/x"]


@pytest.mark.slow
def test_a_joblib_multirun_lands_completely_on_the_server(server: Server, tmp_path: Path) -> None:
    experiment = "server-joblib"  # its own on the module's server
    proc = run_py(
        tmp_path,
        server.uri,
        "-m",
        "seed=0,1,2,3",
        "smoke=true",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
        f"mlflow.experiment={experiment}",
    )
    rc = proc.wait(timeout=600)
    assert rc == 0, describe(tmp_path, server, rc)
    check_sweep_landed(server, tmp_path / "sweep", 4, tmp_path, experiment)
    exp_id = server.client().get_experiment_by_name(experiment).experiment_id
    # in the server's artifact root, under the experiment's id (mlflow-artifacts:/<id>/...)
    stored = list((server.artifacts / exp_id).rglob("timeseries.csv"))
    assert len(stored) == 4, stored
    assert "Traceback" not in (tmp_path / "run.err").read_text()


@pytest.mark.slow
def test_a_figure_run_lands_completely_on_the_server(server: Server, tmp_path: Path) -> None:
    out = tmp_path / "fig"
    proc = subprocess.run(
        [sys.executable, "-m", "experiments", "fig9d", "smoke=true", "seeds=2", "--out", str(out)],
        cwd=ROOT,
        env=env_without_uri(MLFLOW_TRACKING_URI=server.uri),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}\n{server.log()}"
    client = server.client()
    exp = client.get_experiment_by_name("figure-fig9d")
    assert exp is not None and exp.artifact_location.startswith("mlflow-artifacts:")
    runs = client.search_runs([exp.experiment_id])
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    (parent,) = parents
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    assert parent.info.status == "FINISHED"
    assert len(children) == 2 * 2 and len(runs) == 5  # 2 runs (saturating, quadratic) x 2 seeds
    assert {r.info.status for r in children} == {"FINISHED"}
    for run in children:
        history = client.get_metric_history(run.info.run_id, "tracking_error")
        assert sorted(m.step for m in history) == list(range(SMOKE_ITERATIONS))
        assert {"summary.json", "timeseries.csv"} <= {
            a.path for a in client.list_artifacts(run.info.run_id)
        }
    report = Path(client.download_artifacts(parent.info.run_id, "fig9d.md", str(tmp_path)))
    assert report.read_text() == (out / "fig9d.md").read_text()


@pytest.mark.process
@pytest.mark.slow
def test_a_server_restarted_mid_sweep_loses_nothing(tmp_path: Path) -> None:
    """SIGTERM to the server once job 1 of a sequential 6-job multirun has its run; a new
    server on the same port and backend 3 s after it exited. The jobs wait in MLflow's HTTP
    retries (a refused connection is retried, even for a write that is not idempotent);
    every run, metric and artifact is there at the end, nothing twice."""
    jobs = 6
    srv = Server(tmp_path)
    srv.start()
    try:
        proc = run_py(
            tmp_path, srv.uri, "-m", f"seed={','.join(map(str, range(jobs)))}", "smoke=true"
        )
        deadline = time.monotonic() + 300
        while not any(r.data.tags.get("pmoloc.job") == "1" for r in srv.runs("runs")):
            assert proc.poll() is None and time.monotonic() < deadline, describe(
                tmp_path, srv, proc.poll()
            )
            time.sleep(0.2)
        srv.stop(signal.SIGTERM)
        time.sleep(3)
        assert proc.poll() is None, "the sweep ended while the server was down"
        srv.start()
        rc = proc.wait(timeout=600)
        assert rc == 0, describe(tmp_path, srv, rc)
        check_sweep_landed(srv, tmp_path / "sweep", jobs, tmp_path)
        assert srv.starts == 2
        err = (tmp_path / "run.err").read_text()
        assert "Traceback" not in err and "tracking_error" not in err, err
    finally:
        srv.stop()


@pytest.mark.slow
def test_make_ui_is_one_web_worker_and_nothing_else(tmp_path: Path) -> None:
    """``make ui`` on a store of its own (STORE=...): it answers /health with two processes
    in all (mlflow's launcher and one uvicorn worker: no huey job consumers), and a SIGTERM
    ends them all."""
    if not Path("/proc/self/stat").exists():
        pytest.skip("needs /proc to list the server's processes")
    port = free_port()
    # an empty store with MLflow's schema (what the first start would migrate: not its subject)
    store = new_store(tmp_path / "ui.db", artifact_root="mlflow-artifacts:/")
    cmd = make_command("ui", PORT=str(port), STORE=store)
    env, opt = mlflow_options(cmd)
    assert env == {"MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    assert (opt["--workers"], opt["--backend-store-uri"]) == ("1", store)
    assert make_command("ui")[-1] == f"sqlite:///{ROOT / 'mlflow.db'}"  # the embedded store
    with open(tmp_path / "ui.log", "w") as log:
        proc = subprocess.Popen(
            cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
    try:
        deadline = time.monotonic() + 180
        while True:
            assert proc.poll() is None, (tmp_path / "ui.log").read_text()[-3000:]
            assert time.monotonic() < deadline, (tmp_path / "ui.log").read_text()[-3000:]
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                time.sleep(0.25)
        time.sleep(2)  # past start-up: anything it would launch beside the worker is up
        procs = session_processes(proc.pid)
        assert len(procs) == 2 and sum("uvicorn" in p for p in procs) == 1, procs
        assert not any("huey" in p for p in procs), procs
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
        deadline = time.monotonic() + 30
        while session_processes(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert session_processes(proc.pid) == []
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
