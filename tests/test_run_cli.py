"""The real command line (DESIGN §11): ``python run.py ...`` in subprocesses.

Every run writes to a temporary MLflow store (``mlflow.tracking_uri=sqlite:///<tmp>/mlflow.db``)
and a temporary Hydra output directory, so nothing is written in the repository. Each
subprocess costs ~10 s of imports: the runs are module-scoped fixtures shared by the tests.
"""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import mlflow
import pytest
from contract import OPTIONAL_METRICS, SECTION8_METRICS
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
TIMESERIES_HEADER = ["t", "iteration", "reference", "angle", "pressure", "u", "u_opt", "v",
                     "late_ms"]  # fmt: skip
ARTIFACTS = {"tracking.png", "config.yaml", "summary.json", "timeseries.csv"}
TABLE_HEADER = ("iter", "ref (deg)", "error (deg)", "rel. err")


@dataclass
class Cli:
    """One finished ``run.py`` subprocess and where it wrote."""

    proc: subprocess.CompletedProcess[str]
    tmp: Path
    db: Path
    out: Path

    @property
    def uri(self) -> str:
        return f"sqlite:///{self.db}"

    def client(self) -> mlflow.MlflowClient:
        return mlflow.MlflowClient(tracking_uri=self.uri)

    def runs(self) -> list:
        client = self.client()
        ids = [e.experiment_id for e in client.search_experiments()]
        return client.search_runs(ids) if ids else []


def run_cli(tmp: Path, *args: str, out_key: str = "hydra.run.dir") -> Cli:
    db, out = tmp / "mlflow.db", tmp / "out"
    env = {
        k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "HYDRA_FULL_ERROR")
    }
    proc = subprocess.run(
        [
            sys.executable,
            "run.py",
            *args,
            f"mlflow.tracking_uri=sqlite:///{db}",
            f"{out_key}={out}",
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    return Cli(proc, tmp, db, out)


def _describe(cli: Cli) -> str:
    return (
        f"exit {cli.proc.returncode}\n--- stdout\n{cli.proc.stdout}\n--- stderr\n{cli.proc.stderr}"
    )


@pytest.fixture(scope="module")
def smoke(tmp_path_factory: pytest.TempPathFactory) -> Cli:
    cli = run_cli(tmp_path_factory.mktemp("smoke"), "smoke=true")
    assert cli.proc.returncode == 0, _describe(cli)
    return cli


@pytest.fixture(scope="module")
def multirun(tmp_path_factory: pytest.TempPathFactory) -> Cli:
    tmp = tmp_path_factory.mktemp("multirun")
    cli = run_cli(
        tmp,
        "-m",
        "controller.error_gain=0.05,0.1",
        "smoke=true",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
        out_key="hydra.sweep.dir",
    )
    assert cli.proc.returncode == 0, _describe(cli)
    return cli


# ---------------------------------------------------------------- python run.py smoke=true
def test_smoke_run_prints_the_table_and_the_summary(smoke: Cli) -> None:
    out = smoke.proc.stdout
    lines = out.splitlines()
    header = [i for i, line in enumerate(lines) if all(h in line for h in TABLE_HEADER)]
    assert len(header) == 1, out
    rows = lines[header[0] + 1 : header[0] + 4]
    assert [int(r.split()[0]) for r in rows] == [0, 1, 2], out  # smoke: 3 iterations
    assert "mean tracking error" in out
    assert "rise" in out and "settling" in out and "overshoot" in out
    assert f"outputs: {smoke.out}" in out
    assert f"mlflow ui --backend-store-uri {smoke.uri}" in out
    assert "Traceback" not in smoke.proc.stderr


def test_smoke_run_writes_its_files(smoke: Cli) -> None:
    for name in ("summary.json", "timeseries.csv", "tracking.png", "config.yaml"):
        assert (smoke.out / name).is_file(), name
    summary = json.loads((smoke.out / "summary.json").read_text())
    assert summary["status"] == "FINISHED"
    for name in SECTION8_METRICS:
        assert name in summary, name
    assert len(summary["iterations"]) == 3
    assert math.isclose(
        summary["mean_tracking_error"],
        sum(it["tracking_error"] for it in summary["iterations"]) / 3,
    )
    with open(smoke.out / "timeseries.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == TIMESERIES_HEADER
    iterations = {int(float(r[1])) for r in rows[1:]}
    assert {0, 1, 2} <= iterations
    assert (smoke.out / "tracking.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the Hydra output dir is the one given, nothing went to the repository's outputs/
    assert (smoke.out / ".hydra" / "config.yaml").is_file()


def test_smoke_run_is_logged_to_mlflow(smoke: Cli) -> None:
    runs = smoke.runs()
    assert len(runs) == 1
    run = runs[0]
    client = smoke.client()
    assert run.info.status == "FINISHED"
    assert run.data.params["controller.sigma_c"] == "0.1"
    assert run.data.params["actuator.name"] == "A"
    history = client.get_metric_history(run.info.run_id, "tracking_error")
    assert sorted(m.step for m in history) == [0, 1, 2]
    summary = json.loads((smoke.out / "summary.json").read_text())
    by_step = {m.step: m.value for m in history}
    for it in summary["iterations"]:
        assert math.isclose(by_step[it["iteration"]], it["tracking_error"], rel_tol=1e-5)
    for name in SECTION8_METRICS:  # the undefined ones: test_..._logs_every_section8_metric
        if summary[name] is not None:
            assert math.isclose(run.data.metrics[name], summary[name], rel_tol=1e-5), name
            assert len(repr(run.data.metrics[name]).lstrip("-0.").replace(".", "")) <= 8
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert ARTIFACTS <= artifacts


def check_every_section8_metric(
    request: pytest.FixtureRequest, runs: list, summaries: list[dict]
) -> None:
    """Every run has every §8 metric in MLflow, NaN ones included (a step that never settles);
    the iteration indices exactly when they are defined (no sentinel for "never")."""
    for run, summary in zip(runs, summaries, strict=True):
        missing = [n for n in SECTION8_METRICS if n not in run.data.metrics]
        expected_missing = [n for n in OPTIONAL_METRICS if summary[n] is None]
        assert missing == expected_missing, (run.data.params["controller.error_gain"], missing)
        assert run.data.metrics["converged"] == (summary["converged_iteration"] is not None)


def test_smoke_run_logs_every_section8_metric(request: pytest.FixtureRequest, smoke: Cli):
    summary = json.loads((smoke.out / "summary.json").read_text())
    check_every_section8_metric(request, smoke.runs(), [summary])


def test_smoke_config_artifact_is_the_config_that_ran(smoke: Cli) -> None:
    params = smoke.runs()[0].data.params
    assert params["reference.num_steps"] == "3"
    saved = OmegaConf.load(smoke.out / "config.yaml")
    assert saved.reference.num_steps == 3
    assert saved.loop.num_init_samples == 40


# ---------------------------------------------------------------- a bad value
def test_bad_value_exits_2_with_one_line_and_no_run(tmp_path: Path) -> None:
    cli = run_cli(tmp_path, "controller.sigma_c=-1")
    assert cli.proc.returncode == 2, _describe(cli)
    err = [line for line in cli.proc.stderr.splitlines() if line.strip()]
    assert len(err) == 1, _describe(cli)
    assert "controller.sigma_c" in err[0]
    assert not any(h in cli.proc.stdout for h in TABLE_HEADER), _describe(cli)
    assert not cli.db.exists() or cli.runs() == []
    assert not (tmp_path / "mlartifacts").exists()
    assert not (cli.out / "summary.json").exists()


# ---------------------------------------------------------------- a Hydra multirun
def children(cli: Cli) -> list:
    return [r for r in cli.runs() if "mlflow.parentRunId" in r.data.tags]


def test_joblib_multirun_lands_two_runs_nested_under_one_parent(multirun: Cli) -> None:
    """Two parallel joblib jobs write to one SQLite store; both land, nested under the
    sweep's parent run, each named by its overrides."""
    assert "Joblib.Parallel(n_jobs=2" in multirun.proc.stdout + multirun.proc.stderr
    runs = children(multirun)
    parents = [r for r in multirun.runs() if r.data.tags.get("sweep") == "true"]
    assert len(runs) == 2 and len(parents) == 1
    assert {r.data.tags["mlflow.parentRunId"] for r in runs} == {parents[0].info.run_id}
    assert parents[0].info.status == "FINISHED"
    assert sorted(r.info.run_name for r in runs) == [
        "controller.error_gain=0.05 | smoke=True (smoke)",
        "controller.error_gain=0.1 | smoke=True (smoke)",
    ]
    assert all(r.info.status == "FINISHED" for r in runs)
    assert sorted(r.data.params["controller.error_gain"] for r in runs) == ["0.05", "0.1"]
    assert len({r.info.run_id for r in runs}) == 2
    for job in ("0", "1"):
        assert (multirun.out / job / "summary.json").is_file(), job
    assert (multirun.out / "multirun.yaml").is_file()


def test_multirun_every_run_logs_every_section8_metric(
    request: pytest.FixtureRequest, multirun: Cli
) -> None:
    summaries = [json.loads((multirun.out / j / "summary.json").read_text()) for j in "01"]
    runs = sorted(children(multirun), key=lambda r: float(r.data.params["controller.error_gain"]))
    check_every_section8_metric(request, runs, summaries)  # job 0: 0.05, job 1: 0.1


def test_runs_read_well_in_the_mlflow_ui(smoke: Cli) -> None:
    """Model-development experiments (not the GenAI view), smoke runs named as such, and only
    the values a run used as params (the actuator's tuning defaults are logged as controller.*)."""
    (run,) = smoke.runs()
    exp = smoke.client().get_experiment(run.info.experiment_id)
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"
    assert run.info.run_name == "pmoloc-A-seed0 (smoke)"
    params = run.data.params
    assert not any(k.startswith("actuator.tuning.") for k in params)
    assert params["controller.sigma_c"] == "0.1" and params["actuator.u_max"] == "120.0"


def test_every_run_carries_its_code_identity(smoke: Cli, multirun: Cli) -> None:
    """MLflow's standard source tags plus the package version, a dirty flag and the command."""
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    for run in smoke.runs() + multirun.runs():  # the sweep's parent run too
        tags = run.data.tags
        assert tags["mlflow.source.git.commit"] == head
        assert tags["mlflow.source.type"] == "LOCAL" and tags["mlflow.user"]
        assert tags["pmoloc.version"] and tags["git_dirty"] in ("true", "false")
        assert tags["pmoloc.torch_threads"] == os.environ.get("PMOLOC_TORCH_THREADS", "1")
        assert tags["command"].startswith("python ") and "run.py" in tags["command"]
        assert "smoke=true" in tags["command"]
    assert smoke.runs()[0].data.tags["mlflow.source.name"] == "run.py"


def controller_module(cls: str, act: str, imports: str = "") -> str:
    """The source of a user's controller module (for ``controller._target_=<module>.<cls>``
    with ``PYTHONPATH`` at its directory): a controller that learns nothing and whose
    ``act(self, x, r)`` has the body ``act`` (indented by 8 spaces, e.g. a fault)."""
    body = "\n".join("        " + line for line in act.strip().splitlines())
    return f"""{imports.strip()}


class {cls}:
    def __init__(self, name="{cls.lower()}", **options):
        self.name = name

    def learn(self, X, U, Y):
        pass

    def begin_iteration(self, reference):
        pass

    def act(self, x, r):
{body}
"""
