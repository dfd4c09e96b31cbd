"""Faults of data, resources, validation and error lines: nothing measured is lost, nothing
runs without bound, a bad value is one line naming the key, no traceback.

Real components: real ``run.py`` processes (started together for "the same second"), a real
tmpfs filled to the last byte (root only: skipped otherwise), a real read-only remount of the
store's file system, real SQLite and Optuna files, real Hydra composition. No network traffic
leaves the machine: the unresolvable host is ``.invalid`` (RFC 6761: it fails at DNS).
"""

from __future__ import annotations

import contextlib
import copy
import csv
import json
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import mlflow
import numpy as np
import pytest
from shared import describe, new_store
from shared import run_status as run_py_here
from test_faults_sweep import run_here
from test_run_cli import ROOT, run_cli

from pmoloc.config.build import check_finite
from pmoloc.controllers.pmoloc import PmolocConfig
from pmoloc.errors import ConfigError, OutputError, StoreError
from pmoloc.plants.datasets import ActuatorDataset, DatasetError, format_row, load_dataset
from pmoloc.plants.surrogate import GPSurrogatePlant
from pmoloc.references import Steps
from pmoloc.runner import run_experiment
from pmoloc.tracking.store import repair_runs
from pmoloc.tracking.tracker import RunTracker

MAX_D1_ROWS = 2400  #: pmoloc.plants.surrogate.MAX_D1_ROWS, the documented cap
MAX_MAGNITUDE = 1e15  #: pmoloc.config.build.MAX_MAGNITUDE, the documented bound
ROOT_ONLY = pytest.mark.skipif(os.geteuid() != 0, reason="mounting a file system needs root")


def clean_env(**extra: str) -> dict[str, str]:
    drop = ("MLFLOW_TRACKING_URI", "HYDRA_FULL_ERROR")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return {**env, **extra}


def err_lines(proc: subprocess.CompletedProcess[str]) -> list[str]:
    return [line for line in proc.stderr.splitlines() if line.strip()]


def all_runs(uri: str) -> list:
    client = mlflow.MlflowClient(tracking_uri=uri)
    ids = [e.experiment_id for e in client.search_experiments()]
    return client.search_runs(ids) if ids else []


@contextlib.contextmanager
def mounted_tmpfs(where: Path, size: str = "64k"):
    where.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {done.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def remount(where: Path, mode: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{mode}", str(where)], check=True)


@pytest.fixture(scope="module")
def smoke_config() -> dict:
    """``run.py smoke=true controller=ilmpc`` (3 iterations, no GP: a quick real run)."""
    from experiments.runner import compose_run

    return compose_run(["smoke=true", "controller=ilmpc"])


def config_for(base: dict, uri: str) -> dict:
    cfg = copy.deepcopy(base)
    cfg["mlflow"]["tracking_uri"] = uri
    return cfg


# ---------------------------------------------------------------- unique, claimed directories
@pytest.mark.process
def test_two_sweeps_started_together_get_their_own_directories(tmp_path: Path) -> None:
    """Two ``-m seed=0,1`` sweeps started at the same moment in one directory, with the
    default ``hydra.sweep.dir``: each has its own directory, parent and two children."""
    # the schema, once (a copy of the session's initialised store: what MLflow creates)
    uri = new_store(tmp_path / "mlflow.db", cwd=tmp_path)
    cmd = [
        sys.executable,
        str(ROOT / "run.py"),
        "-m",
        "seed=0,1",
        "smoke=true",
        "controller=ilmpc",
        f"mlflow.tracking_uri={uri}",
    ]
    procs = [
        subprocess.Popen(
            cmd,
            cwd=tmp_path,
            env=clean_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    for proc in procs:
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-3000:]
    sweeps = sorted((tmp_path / "multirun").glob("*/*"))
    assert len(sweeps) == 2, sweeps
    for sweep in sweeps:
        assert sorted(p.name for p in sweep.iterdir() if p.is_dir()) == ["0", "1"]
        for job in ("0", "1"):
            rows = list(csv.reader((sweep / job / "timeseries.csv").open()))
            ts = [float(r[0]) for r in rows[1:]]
            assert ts == sorted(ts), "rows of two runs interleaved"
    runs = all_runs(uri)
    parents = [r for r in runs if r.data.tags.get("sweep") == "true"]
    assert len(parents) == 2 and all(p.info.status == "FINISHED" for p in parents)
    for parent in parents:
        children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
        assert len(children) == 2 and parent.data.metrics["jobs_finished"] == 2


HOLD_CLAIM = """
import sys
from pmoloc.tracking.paths import DirClaim
claim = DirClaim(sys.argv[1])
print("held", flush=True)
sys.stdin.readline()
"""


@pytest.mark.process
def test_a_directory_in_use_is_refused_not_merged(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_CLAIM, str(out)],
        env=clean_env(),
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    from pmoloc.tracking.paths import is_claimed

    try:
        assert holder.stdout.readline().strip() == "held"
        assert is_claimed(out)
        # the run refused: run.py's entry function in this process (the claim it meets is
        # another process's: that one is real)
        cli = run_here(tmp_path, "smoke=true", "controller=ilmpc")
        assert cli.proc.returncode == 1, describe(cli)
        (line,) = err_lines(cli.proc)
        assert "in use by another run" in line and str(out) in line
        assert not (out / "summary.json").exists() and not (out / "timeseries.csv").exists()
        assert all_runs(cli.uri) == [] if cli.db.exists() else True
    finally:
        holder.communicate("\n", timeout=30)
    assert not is_claimed(out)  # the claim died with its process


@pytest.mark.process
def test_a_sweep_directory_of_another_sweep_is_refused(tmp_path: Path) -> None:
    sweep = tmp_path / "out"
    sweep.mkdir()
    (sweep / "mlflow_parent_run_id").write_text("0" * 32)
    cli = run_cli(tmp_path, "-m", "seed=0,1", "smoke=true", out_key="hydra.sweep.dir")
    assert cli.proc.returncode == 1, describe(cli)
    assert "holds another sweep already" in cli.proc.stderr
    assert "Traceback" not in cli.proc.stderr
    assert not (sweep / "0").exists()


def test_a_claim_is_exclusive_and_released() -> None:
    import tempfile

    from pmoloc.tracking.paths import DirClaim

    with tempfile.TemporaryDirectory() as d:
        first = DirClaim(d)
        with pytest.raises(BlockingIOError, match="in use by another run"):
            DirClaim(d)
        first.release()
        DirClaim(d).release()


@pytest.mark.parametrize(
    ("value", "expected"),
    [("../../../../w/x", "w_x"), ("pmoloc", "pmoloc"), ("a b/c", "a_b_c"), ("..", "_"), ("", "_")],
)
def test_names_are_one_path_component(value: str, expected: str) -> None:
    from pmoloc.tracking.paths import safe_name

    assert safe_name(value) == expected


def test_a_name_cannot_place_the_run_outside_outputs(tmp_path: Path, monkeypatch) -> None:
    """Where a run with the default ``hydra.run.dir`` writes, from a working directory deep
    down (``run.py``'s entry function, in this process: what the run computes)."""
    work = tmp_path / "a" / "b" / "c" / "d"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    uri = new_store(tmp_path / "mlflow.db")  # a fresh store (a copy of the session's)
    proc = run_py_here(
        "smoke=true",
        "controller=ilmpc",
        "controller.name=../../../../w/x",
        f"mlflow.tracking_uri={uri}",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (summary,) = work.glob("outputs/*/*/summary.json")
    assert summary.parent.name.endswith("_w_x")
    assert not (tmp_path / "w").exists() and not (work / "w").exists()


# ---------------------------------------------------------------- a full output disk
@ROOT_ONLY
@pytest.mark.process
def test_a_full_output_disk_loses_no_sample_and_leaves_no_empty_summary(
    tmp_path: Path, smoke_config: dict, monkeypatch
) -> None:
    """A real 64 KiB tmpfs as the output directory, filled to the last byte after the first
    iteration: every sample reaches MLflow's artifact store (and a rescue copy), there is no
    0-byte ``summary.json``, the run says where its files went."""
    monkeypatch.setenv("PMOLOC_RESCUE_DIR", str(tmp_path / "rescue"))
    uri = new_store(tmp_path / "mlflow.db")  # a fresh store (a copy of the session's)
    with mounted_tmpfs(tmp_path / "out") as out:

        def fill(res) -> None:
            if res.index == 0:
                with open(out / "filler", "wb", buffering=0) as f:
                    with contextlib.suppress(OSError):
                        while True:
                            f.write(b"\0" * 512)

        outcome = run_experiment(config_for(smoke_config, uri), out, callbacks=[fill])
        summary = out / "summary.json"
        assert not summary.exists() or json.loads(summary.read_text())["iterations"]
        assert not (summary.exists() and summary.stat().st_size == 0)
    rows = outcome.result.timeseries.rows
    assert len(outcome.result.iterations) == 3 and len(rows) > 0
    client = mlflow.MlflowClient(tracking_uri=uri)
    local = Path(client.download_artifacts(outcome.run_id, "timeseries.csv", str(tmp_path)))
    logged = list(csv.reader(local.open()))[1:]
    assert len(logged) == len(rows)  # every sample, none lost
    np.testing.assert_allclose(np.array(logged, dtype=float), np.array(rows), rtol=1e-5)
    run = client.get_run(outcome.run_id)
    assert run.info.status == "FAILED"
    assert "logged to MLflow" in run.data.tags["timeseries_error"]
    rescued = list((tmp_path / "rescue").glob("pmoloc-rescue-*/summary.json"))
    assert len(rescued) == 1 and json.loads(rescued[0].read_text())["iterations"]


# ---------------------------------------------------------------- a run the store left RUNNING
@ROOT_ONLY
@pytest.mark.parametrize("how", ["next start", "repair command"])
@pytest.mark.process
def test_a_run_left_running_by_an_unwritable_store_is_repaired(
    tmp_path: Path, smoke_config: dict, how: str
) -> None:
    """The store's file system fills before the run ends: MLflow keeps the run RUNNING
    while its files say FAILED. At the next start on that store (or ``python -m
    pmoloc.tracking.store repair``) it is ended FAILED with that reason."""
    with mounted_tmpfs(tmp_path / "store", size="8m") as store:
        uri = new_store(store / "mlflow.db")  # a fresh store (a copy of the session's)
        tracker = RunTracker(
            tmp_path / "out", "runs", "victim", tracking_uri=uri, retry_budget_s=1.0
        )
        filler = store / "filler"
        with open(filler, "wb", buffering=0) as f, contextlib.suppress(OSError):
            while True:
                f.write(b"\0" * 512)
        tracker.log_metrics({"x": 1.0})
        try:
            status, reason = tracker.end("FINISHED")
        finally:
            filler.unlink()
        assert status == "FAILED" and "MLflow logging" in reason
        client = mlflow.MlflowClient(tracking_uri=uri)
        assert client.get_run(tracker.run_id).info.status == "RUNNING"  # the defect's state
        (tmp_path / "out" / "summary.json").write_text(
            json.dumps({"status": status, "reason": reason})
        )  # what save() writes
        if how == "next start":
            RunTracker(tmp_path / "next", "runs", "next", tracking_uri=uri).end()
        else:
            proc = subprocess.run(
                [sys.executable, "-m", "pmoloc.store", "repair", "--tracking-uri", uri],
                cwd=ROOT,
                env=clean_env(),
                capture_output=True,
                text=True,
                timeout=300,
            )
            assert proc.returncode == 0, proc.stderr
            assert "1 run(s) repaired" in proc.stdout and tracker.run_id in proc.stdout
        run = client.get_run(tracker.run_id)
        assert run.info.status == "FAILED"
        assert "summary.json" in run.data.tags["failure_reason"]
        assert "MLflow logging" in run.data.tags["failure_reason"]


def test_a_live_run_is_not_repaired(tmp_path: Path) -> None:
    uri = new_store(tmp_path / "mlflow.db")  # a fresh store (a copy of the session's)
    alive = RunTracker(tmp_path / "alive", "runs", "alive", tracking_uri=uri)
    RunTracker(tmp_path / "other", "runs", "other", tracking_uri=uri).end()
    client = mlflow.MlflowClient(tracking_uri=uri)
    assert client.get_run(alive.run_id).info.status == "RUNNING"
    alive.end()
    assert client.get_run(alive.run_id).info.status == "FINISHED"


def test_a_run_that_ends_while_another_start_looks_is_not_repaired(tmp_path: Path) -> None:
    """Two sweeps on one store: a start lists the runs still RUNNING, and one of them ends
    (ended in the store, then its claim released) before the start checks its claim. The
    start must not end that finished run FAILED from its stale listing."""
    uri = new_store(tmp_path / "mlflow.db")  # a fresh store (a copy of the initialised one)
    owner = RunTracker(tmp_path / "owner", "runs", "owner", tracking_uri=uri)

    class EndsAfterListing:  # the store's own client; the owner ends between two of its calls
        def __init__(self, client: mlflow.MlflowClient) -> None:
            self.client = client

        def __getattr__(self, name: str):
            return getattr(self.client, name)

        def search_runs(self, *args, **kwargs):
            page = self.client.search_runs(*args, **kwargs)
            owner.end()
            return page

    client = mlflow.MlflowClient(tracking_uri=uri)
    listed = client.search_runs([owner.experiment_id], "attributes.status = 'RUNNING'")
    assert [r.info.run_id for r in listed] == [owner.run_id]  # the listing sees it RUNNING
    assert repair_runs(EndsAfterListing(client), quiet=True) == 0
    run = client.get_run(owner.run_id)
    assert run.info.status == "FINISHED" and "failure_reason" not in run.data.tags


# ---------------------------------------------------------------- store faults: permanent
@pytest.mark.parametrize(
    ("kind", "words"),
    [
        ("directory", "is a directory"),
        ("proc", "virtual file system"),
        ("dns", "cannot be resolved"),
        ("sqlite://", "in-memory"),
        ("sqlite:///:memory:", "in-memory"),
    ],
)
def test_a_permanent_store_fault_is_one_line_at_once(
    tmp_path: Path, kind: str, words: str, monkeypatch
) -> None:
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")  # should MLflow be asked at all
    uri = {
        "directory": f"sqlite:///{tmp_path}",
        "proc": "sqlite:////proc/pmoloc/mlflow.db",
        "dns": "http://nosuchhost.invalid:5000",
    }.get(kind, kind)
    with pytest.raises(StoreError) as excinfo:
        RunTracker(tmp_path / "out", "runs", "run", tracking_uri=uri)
    assert words in str(excinfo.value) and "\n" not in str(excinfo.value)
    from pmoloc.tracking.store import check_store_uri

    with pytest.raises(StoreError):
        check_store_uri(uri)  # before any MLflow client exists


def test_a_memory_store_is_refused_by_run_py(tmp_path: Path) -> None:
    proc = run_py_here(  # refused before a run starts: run.py's entry function, in this process
        "smoke=true", "mlflow.tracking_uri=sqlite:///:memory:", f"hydra.run.dir={tmp_path / 'out'}"
    )
    assert proc.returncode == 1
    (line,) = err_lines(proc)
    assert "in-memory" in line and "no such table" not in line


# ---------------------------------------------------------------- a sweep job that does not compose
@pytest.mark.process  # a multirun, if in this process: make test-fast leaves those out
def test_a_job_that_does_not_compose_is_recorded_and_the_others_run(tmp_path: Path) -> None:
    """A sequential sweep: its jobs run in the launching process, so ``run.py``'s entry
    function runs it here."""
    cli = run_here(
        tmp_path,
        "-m",
        "actuator=A,nosuch",
        "smoke=true",
        "controller=ilmpc",
        out_key="hydra.sweep.dir",
    )
    assert cli.proc.returncode == 1, describe(cli)
    assert "Traceback" not in cli.proc.stderr
    runs = cli.runs()
    (parent,) = [r for r in runs if r.data.tags.get("sweep") == "true"]
    children = {
        r.data.tags["pmoloc.job"]: r
        for r in runs
        if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id
    }
    assert sorted(children) == ["0", "1"]
    assert children["0"].info.status == "FINISHED"
    assert children["1"].info.status == "FAILED"
    assert "actuator/nosuch" in children["1"].data.tags["failure_reason"]
    assert children["1"].data.tags["pmoloc.overrides"].startswith("actuator=nosuch")
    assert parent.info.status == "FAILED"
    assert parent.data.metrics["jobs_finished"] == 1 and parent.data.metrics["jobs_failed"] == 1
    assert (cli.out / "0" / "summary.json").exists()


# ---------------------------------------------------------------- bad values: one line, the key
BAD_VALUES = [
    (("reference=steps", "reference.values=[[1,2]]"), "reference.values"),
    (("controller.sigma_c=1e-300",), "controller.sigma_c"),
    (("actuator.u_max=1e300", "actuator.physics.p_max=1e300"), "actuator."),
]


@pytest.mark.parametrize(("args", "key"), [pytest.param(*v, id=" ".join(v[0])) for v in BAD_VALUES])
def test_a_bad_value_is_one_line_naming_the_key(tmp_path: Path, args, key: str) -> None:
    # refused before a run starts: run.py's entry function, in this process
    cli = run_here(tmp_path, "smoke=true", *args, store=False)
    assert cli.proc.returncode == 2, describe(cli)
    (line,) = err_lines(cli.proc)
    assert line.startswith(f"config error: {key}"), line
    assert not cli.db.exists() and not (cli.out / "summary.json").exists()


def test_nested_reference_values_are_refused() -> None:
    with pytest.raises(ConfigError, match="reference.values"):
        Steps([[1, 2]])
    assert Steps([1, 2]).values.tolist() == [1.0, 2.0]


def test_an_underflowing_sigma_c_is_refused_naming_the_key() -> None:
    with pytest.raises(ConfigError, match="controller.sigma_c: must be at least"):
        PmolocConfig(0, 120, 0, 130, sigma_c=1e-300)
    PmolocConfig(0, 120, 0, 130, sigma_c=1e-6)  # the bound itself: 1/sigma_c^2 = 1e12, finite


def test_magnitudes_beyond_the_bound_are_refused() -> None:
    with pytest.raises(ConfigError, match="actuator.u_max: expected a magnitude"):
        check_finite({"actuator": {"u_max": 1e300}})
    with pytest.raises(ConfigError, match="seed"):
        check_finite({"seed": 10**20})
    check_finite({"actuator": {"u_max": MAX_MAGNITUDE}, "smoke": True})


def write_d1(path: Path, t: np.ndarray) -> Path:
    rng = np.random.default_rng(0)
    lines = ["t_s,u_kPa,pressure_kPa,angle_deg"]
    lines += [
        format_row(ti, 10.0, 10.0 + rng.normal(), 20.0 + rng.normal()).rstrip("\n") for ti in t
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_time_gap_in_a_dataset_is_refused(tmp_path: Path) -> None:
    t = np.arange(200) * 0.1
    t[150:] += 1000.0  # a 1000 s pause inside the recording
    with pytest.raises(DatasetError, match="gap of 1000.1 s") as excinfo:
        load_dataset(write_d1(tmp_path / "D1.csv", t))
    assert "line 152" in str(excinfo.value)
    with pytest.raises(DatasetError, match="gap"):
        ActuatorDataset(t, np.full(200, 10.0), np.full(200, 10.0), np.full(200, 20.0)).validate()
    load_dataset(write_d1(tmp_path / "ok.csv", np.arange(200) * 0.1))


def test_the_surrogates_exact_gp_is_capped_with_the_number(tmp_path: Path) -> None:
    n = MAX_D1_ROWS + 1
    t = np.arange(n) * 0.1
    rng = np.random.default_rng(0)
    d1 = ActuatorDataset(
        t,
        rng.uniform(0, 100, n),
        rng.uniform(0, 100, n),
        rng.uniform(0, 100, n),
        path=tmp_path / "D1.csv",
    )
    with pytest.raises(ConfigError, match=f"plant.dataset: .*{n} rows.*at most {MAX_D1_ROWS}"):
        GPSurrogatePlant(d1, u_min=0, u_max=120, x_min=0, x_max=130)


def test_zero_size_steps_are_not_logged_as_nan(tmp_path: Path, smoke_config: dict) -> None:
    uri = new_store(tmp_path / "mlflow.db")  # a fresh store (a copy of the session's)
    cfg = config_for(smoke_config, uri)
    cfg["reference"] = {
        "_target_": "pmoloc.references.Steps",
        "values": [60, 0, 0],
        "step_duration_s": cfg["reference"].get("step_duration_s", 3.0),
    }
    outcome = run_experiment(cfg, tmp_path / "out")
    assert outcome.result.status == "FINISHED"
    client = mlflow.MlflowClient(tracking_uri=uri)
    run = client.get_run(outcome.run_id)
    for name in ("iteration_rise_time_s", "iteration_settling_time_s", "iteration_overshoot_pct"):
        steps = {m.step for m in client.get_metric_history(outcome.run_id, name)}
        assert 2 not in steps, f"{name} of the zero-size step was logged"
        assert all(
            np.isfinite(m.value) or m.step != 2
            for m in client.get_metric_history(outcome.run_id, name)
        )
    for name in ("rise_time_s", "settling_time_s", "overshoot_pct"):  # the final step's
        assert name not in run.data.metrics


# ---------------------------------------------------------------- one line, never a traceback
def test_an_output_dir_under_a_file_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x")
    proc = run_py_here(  # refused before a run starts: run.py's entry function, here
        "smoke=true",
        f"hydra.run.dir={tmp_path / 'afile' / 'out'}",
        f"mlflow.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}",
    )
    assert proc.returncode == 2  # an output folder that cannot be: a bad config value
    (line,) = err_lines(proc)
    assert str(tmp_path / "afile") in line and "Traceback" not in proc.stderr
    assert not (tmp_path / "mlflow.db").exists()


@ROOT_ONLY
def test_a_read_only_output_dir_is_one_line(tmp_path: Path) -> None:
    with mounted_tmpfs(tmp_path / "ro") as ro:
        remount(ro, "ro")
        proc = run_py_here(  # refused before a run starts: run.py's entry function, here
            "smoke=true",
            f"hydra.run.dir={ro / 'out'}",
            f"mlflow.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}",
        )
    assert proc.returncode == 2
    (line,) = err_lines(proc)
    assert "Read-only file system" in line and "Traceback" not in proc.stderr


def aggregate(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "pmoloc.aggregate", *args],
        cwd=ROOT,
        env=clean_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def finished_store(tmp_path_factory: pytest.TempPathFactory, smoke_config: dict) -> str:
    tmp = tmp_path_factory.mktemp("agg")
    uri = new_store(tmp / "mlflow.db")  # a fresh store (a copy of the session's)
    cfg = config_for(smoke_config, uri)
    for seed in (0, 1):
        cfg["seed"] = seed
        assert run_experiment(cfg, tmp / f"out{seed}").result.status == "FINISHED"
    return uri


@pytest.mark.parametrize("kind", ["corrupt store", "unknown scheme", "out under /proc"])
@pytest.mark.process
def test_aggregate_errors_are_one_line(tmp_path: Path, kind: str, finished_store: str) -> None:
    if kind == "corrupt store":
        db = tmp_path / "mlflow.db"
        db.write_bytes(os.urandom(8192))
        proc = aggregate("runs", "--tracking-uri", f"sqlite:///{db}", "--no-log")
    elif kind == "unknown scheme":
        proc = aggregate("runs", "--tracking-uri", "foo://bar", "--no-log")
    else:
        proc = aggregate("runs", "--tracking-uri", finished_store, "--out", "/proc/x")
    assert proc.returncode == 1, proc.stderr
    (line,) = err_lines(proc)
    assert line.startswith("aggregate: ") and "Traceback" not in proc.stderr


@pytest.mark.process
def test_tune_export_refuses_an_mlflow_store_and_leaves_it_as_it_was(
    tmp_path: Path, smoke_config: dict
) -> None:
    db = tmp_path / "mlflow.db"
    uri = new_store(db)  # a fresh store (a copy of the session's), then a run in it
    RunTracker(tmp_path / "out", "runs", "run", tracking_uri=uri).end()

    def tables() -> set[str]:
        with contextlib.closing(sqlite3.connect(db)) as con:
            return {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}

    before = tables()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pmoloc.tune",
            "export",
            "x",
            "actuator=A",
            f"storage=sqlite:///{db}",
        ],
        cwd=ROOT,
        env=clean_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 1
    (line,) = err_lines(proc)
    assert "not an Optuna storage (an MLflow store)" in line
    assert tables() == before and "studies" not in before


@pytest.mark.process
def test_tuning_with_a_corrupt_optuna_db_is_one_line_and_the_parent_says_why(
    tmp_path: Path,
) -> None:
    (tmp_path / "optuna.db").write_bytes(os.urandom(8192))
    cli = run_cli(
        tmp_path,
        "-m",
        "+tune=pmoloc",
        "hydra/sweeper=optuna",
        "smoke=true",
        "actuator=A",
        "tune.trials=1",
        out_key="hydra.sweep.dir",
    )
    assert cli.proc.returncode == 1, describe(cli)
    assert "Traceback" not in cli.proc.stderr
    assert "tuning not started: optuna storage" in cli.proc.stderr
    (parent,) = [r for r in cli.runs() if r.data.tags.get("sweep") == "true"]
    assert parent.info.status == "FAILED"
    assert "optuna storage" in parent.data.tags["failure_reason"]


def test_an_unwritable_output_dir_of_a_tracker_is_one_error(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("")
    with pytest.raises(OutputError):
        RunTracker(tmp_path / "f" / "out", "runs", "r", tracking_uri=f"sqlite:///{tmp_path}/m.db")


def test_the_documented_bounds_are_the_codes() -> None:
    from pmoloc.config import build
    from pmoloc.plants import surrogate

    assert surrogate.MAX_D1_ROWS == MAX_D1_ROWS and build.MAX_MAGNITUDE == MAX_MAGNITUDE
