"""The real command line (docs/command-line.md): ``python run.py ...`` in subprocesses.

Every run writes to a temporary MLflow store (``mlflow.tracking_uri=sqlite:///<tmp>/mlflow.db``)
and a temporary Hydra output directory, so nothing is written in the repository. Each
subprocess costs ~7 s, most of it imports: the smoke run and the joblib multirun are session
fixtures (``conftest.py``) shared by the tests here and elsewhere; a bad value, refused before
anything runs, is checked through ``run.py``'s own entry function in this process.
"""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
from pathlib import Path

import pytest
from contract import OPTIONAL_METRICS, SECTION8_METRICS
from omegaconf import OmegaConf
from shared import Cli, describe, run_cli, run_in_process  # noqa: F401  run_cli: re-exported

ROOT = Path(__file__).resolve().parents[1]
TIMESERIES_HEADER = [
    "t",
    "iteration",
    "reference",
    "angle",
    "pressure",
    "u",
    "u_opt",
    "v",
    "late_ms",
    "u_applied",
]
ARTIFACTS = {"tracking.png", "config.yaml", "summary.json", "timeseries.csv"}
TABLE_HEADER = ("iter", "ref (deg)", "error (deg)", "rel. err")


@pytest.fixture(scope="module")
def smoke(smoke_run: Cli) -> Cli:
    return smoke_run


@pytest.fixture(scope="module")
def multirun(joblib_multirun: Cli) -> Cli:
    return joblib_multirun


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
    assert f"make -C {ROOT} ui STORE={smoke.uri}" in out  # the venv's mlflow, from anywhere
    assert "settling nan" not in out and " nan " not in out
    assert "Traceback" not in smoke.proc.stderr


def test_a_run_folder_holds_no_empty_log(smoke: Cli) -> None:
    assert [p.name for p in smoke.out.rglob("*.log")] == []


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
    """Every run has every metric of docs/metrics.md in MLflow, NaN ones included (a step that
    never settles);
    the iteration indices exactly when they are defined (no sentinel for "never")."""
    for run, summary in zip(runs, summaries, strict=True):
        missing = [n for n in SECTION8_METRICS if n not in run.data.metrics]
        expected_missing = [n for n in OPTIONAL_METRICS if summary[n] is None]
        assert missing == expected_missing, (run.info.run_name, missing)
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
    cli = run_in_process(tmp_path, "controller.sigma_c=-1")
    assert cli.proc.returncode == 2, describe(cli)
    err = [line for line in cli.proc.stderr.splitlines() if line.strip()]
    assert len(err) == 1, describe(cli)
    assert "controller.sigma_c" in err[0]
    assert not any(h in cli.proc.stdout for h in TABLE_HEADER), describe(cli)
    assert not cli.db.exists() or cli.runs() == []
    assert not (tmp_path / "mlartifacts").exists()
    assert not (cli.out / "summary.json").exists()


@pytest.mark.parametrize(
    ("override", "words"),
    [
        ("bogus=1", "Could not override 'bogus'"),
        ("controller=nope", "Could not find 'controller/nope'"),
    ],
)
def test_a_config_hydra_refuses_exits_2_too(tmp_path: Path, override: str, words: str) -> None:
    """An unknown key or option is a bad config value: status 2 (not Hydra's 1), its
    message, no traceback, nothing logged (refused before anything runs: ``run.py``'s entry
    function in this process)."""
    cli = run_in_process(tmp_path, override)
    assert cli.proc.returncode == 2, describe(cli)
    assert words in cli.proc.stderr and "Traceback" not in cli.proc.stderr, describe(cli)
    assert not cli.db.exists() or cli.runs() == []


# ---------------------------------------------------------------- a Hydra multirun
def children(cli: Cli) -> list:
    return [r for r in cli.runs() if "mlflow.parentRunId" in r.data.tags]


#: the session's joblib multirun (conftest.py): its jobs' run names (the swept keys first), in
#: job order
MULTIRUN_JOBS = [
    f"controller={c}, seed={s} | smoke=True" for c in ("pmoloc", "ilmpc") for s in (0, 1, 2)
]


def test_joblib_multirun_lands_its_runs_nested_under_one_parent(multirun: Cli) -> None:
    """Parallel joblib jobs (one per core) write to one SQLite store; all land, nested under
    the sweep's parent run, each named by its overrides."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert f"Joblib.Parallel(n_jobs={cores}" in multirun.proc.stdout + multirun.proc.stderr
    runs = children(multirun)
    parents = [r for r in multirun.runs() if r.data.tags.get("sweep") == "true"]
    assert len(runs) == len(MULTIRUN_JOBS) and len(parents) == 1
    assert {r.data.tags["mlflow.parentRunId"] for r in runs} == {parents[0].info.run_id}
    assert parents[0].info.status == "FINISHED"
    assert sorted(r.info.run_name for r in runs) == sorted(f"{j} (smoke)" for j in MULTIRUN_JOBS)
    assert all(r.info.status == "FINISHED" for r in runs)
    ran = sorted((r.data.params["controller.name"], r.data.params["seed"]) for r in runs)
    assert ran == sorted((c, s) for c in ("pmoloc", "ilmpc") for s in "012")
    assert len({r.info.run_id for r in runs}) == len(MULTIRUN_JOBS)
    for job in range(len(MULTIRUN_JOBS)):
        assert (multirun.out / str(job) / "summary.json").is_file(), job
    assert (multirun.out / "multirun.yaml").is_file()


def test_multirun_every_run_logs_every_section8_metric(
    request: pytest.FixtureRequest, multirun: Cli
) -> None:
    jobs = range(len(MULTIRUN_JOBS))
    summaries = [json.loads((multirun.out / str(j) / "summary.json").read_text()) for j in jobs]
    runs = sorted(children(multirun), key=lambda r: int(r.data.tags["pmoloc.job"]))
    assert [r.data.tags["pmoloc.job"] for r in runs] == [str(j) for j in jobs]
    check_every_section8_metric(request, runs, summaries)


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


def test_the_store_has_no_empty_default_experiment(smoke: Cli) -> None:
    client = smoke.client()
    assert [e.name for e in client.search_experiments()] == ["runs"]
    default = client.get_experiment_by_name("Default")  # kept, in the trash
    assert default is not None and default.lifecycle_stage == "deleted"
