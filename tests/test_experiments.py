"""The figure runners: every figure in smoke mode into a temporary MLflow store, seeds and
their statistics, reports that never land in reports/ by accident, the freshness check."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import mlflow
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from shared import new_store

from experiments.__main__ import main as experiments_main
from experiments.figures import FIGURES
from experiments.reports import (
    DEPENDS,
    check_reports,
    depends_digest,
    parse_header,
    provenance_lines,
    report_problems,
    update_reports,
    write_summary,
)
from experiments.results import figure_hash
from experiments.runner import CONF_DIR, run_figures
from experiments.studies import ENTRIES, STUDIES
from pmoloc.analysis.aggregate import metric_name
from pmoloc.analysis.verdicts import WORDS as VERDICTS
from pmoloc.config.build import build_experiment
from pmoloc.tracking import runcache
from pmoloc.tracking.provenance import CODE_DIRS, tree_ids

ROOT = Path(__file__).resolve().parents[1]


def _env() -> dict[str, str]:
    drop = ("MLFLOW_TRACKING_URI", "HYDRA_FULL_ERROR", "PMOLOC_COMMAND")
    return {k: v for k, v in os.environ.items() if k not in drop}


#: PILCO's search at pilco_fast's sizes for the figure smoke tests (PILCO's full search makes
#: fig9a's smoke run the suite's longest; the code path is the same)
SMALL_PILCO = (
    "controller.line_searches=10",
    "controller.max_evals=10",
    "controller.model.first_iters=60",
    "controller.model.refit_iters=5",
)


def with_small_pilco(fig):
    """``fig`` with :data:`SMALL_PILCO` after every PILCO run's overrides."""
    runs = tuple(
        (label, (*o, *SMALL_PILCO) if "controller=pilco" in o else o) for label, o in fig.runs
    )
    return dataclasses.replace(fig, runs=runs)


@pytest.mark.parametrize("fid", list(FIGURES))
def test_figure_runs_in_smoke_mode_and_writes_figure_and_report(
    fid: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(ENTRIES, fid, with_small_pilco(ENTRIES[fid]))
    uri = new_store(tmp_path / "mlflow.db")
    (res,) = run_figures(
        [fid], ["smoke=true", f"mlflow.tracking_uri={uri}"], tmp_path / "out", seeds=1, jobs=1
    )
    fig = FIGURES[fid]
    assert set(res.rows) == {label for label, _ in fig.runs} and res.seeds == (0,)
    assert res.claim is not None and res.claim.verdict in VERDICTS
    for ext in ("png", "pdf"):
        assert (tmp_path / "out" / fid / f"{fid}.{ext}").stat().st_size > 1000
    report = (tmp_path / "out" / f"{fid}.md").read_text()
    assert all(label in report for label, _ in fig.runs) and "**Verdict: " in report
    assert parse_header(report)["smoke"].startswith("yes")
    assert report_problems(fid, report, tmp_path / "out") == []  # complete: every table
    for section in (
        "### Deciding tests",
        "p (Holm)",
        "SESOI",
        "### Power analysis",
        "The paper: ",
        "Before → now: ",
    ):
        assert section in report, section
    for paper in fig.paper.values():  # the paper's numbers stand beside ours
        assert all(f"(paper {v:.2f})" in report for v in paper.values())
    assert (tmp_path / "out" / "summary.md").is_file()
    client = mlflow.MlflowClient(uri)
    exp = client.get_experiment_by_name(f"figure-{fid}")
    runs = client.search_runs([exp.experiment_id])
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    assert len(parents) == 1 and len(children) == len(fig.runs)
    assert {r.data.tags["mlflow.parentRunId"] for r in children} == {parents[0].info.run_id}
    assert all(r.info.status == "FINISHED" for r in runs)
    assert all(r.data.tags["seed"] == "0" and "(smoke)" in r.info.run_name for r in children)
    pid = parents[0].info.run_id
    artifacts = {a.path for a in client.list_artifacts(pid)}
    assert {fid, f"{fid}.md", "runs.csv"} <= artifacts
    assert {f"{fid}/{fid}.png", f"{fid}/{fid}.pdf"} <= {
        a.path for a in client.list_artifacts(pid, fid)
    }
    # the report's image links resolve beside it, in the MLflow UI as in reports/
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", report)
    assert links and all(link in {f"{fid}/{fid}.png"} for link in links), links
    label = fig.runs[0][0]
    assert f"{metric_name(label, 'mean_tracking_error', 'mean')}" in parents[0].data.metrics
    assert parents[0].data.tags["claim_verdict"] == res.claim.verdict


def _section(report: str, title: str) -> str:
    return report.split(f"### {title}", 1)[1].split("###", 1)[0]


@pytest.mark.process
def test_experiments_cli_runs_seeds_in_its_own_directory_and_leaves_the_checkout_clean(
    tmp_path: Path,
) -> None:
    """`python -m experiments fig9d seeds=3 smoke=true`: exit 0, says where it wrote, n = 3
    and a verdict in the report, and nothing written to the repository."""
    before = subprocess.run(
        ["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True
    ).stdout
    reports_before = {p: p.stat().st_mtime_ns for p in (ROOT / "reports").rglob("*")}
    new_store(tmp_path / "mlflow.db", cwd=tmp_path)  # the store the command would create there
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "experiments",
            "fig9d",
            "seeds=3",
            "smoke=true",
            f"mlflow.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}",
        ],
        cwd=tmp_path,
        env={**_env(), "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = re.search(r"^wrote (\S+) ", proc.stdout, re.MULTILINE)
    assert m, proc.stdout
    out = Path(m.group(1))
    assert out.is_relative_to(tmp_path / "outputs" / "experiments")
    report = (out / "fig9d.md").read_text()
    runs = _section(report, "Runs")
    assert runs.count("| 3 |") == 2  # both runs over n = 3 seeds
    assert re.search(r"\*\*Verdict: (reproduced|contradicted|inconclusive)\.\*\*", report)
    assert parse_header(report)["seeds"] == "0-2"
    assert (
        subprocess.run(
            ["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True
        ).stdout
        == before
    )
    assert {p: p.stat().st_mtime_ns for p in (ROOT / "reports").rglob("*")} == reports_before


def _untimed(value):
    """``value`` without its wall-time fields (``*_time_s``, the only machine-dependent ones)."""
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if not k.endswith("_time_s")}
    if isinstance(value, list):
        return [_untimed(v) for v in value]
    return value


@pytest.mark.process
def test_results_do_not_depend_on_the_number_of_workers(tmp_path: Path) -> None:
    """Seeded runs in a 2-process pool give the report's numbers of an in-process run exactly."""
    uri = new_store(tmp_path / "mlflow.db")
    args = (["fig9e"], ["smoke=true", f"mlflow.tracking_uri={uri}"])
    (a,) = run_figures(*args, tmp_path / "pool", seeds=2, jobs=2)
    (b,) = run_figures(*args, tmp_path / "inline", seeds=2, jobs=1)
    assert _untimed(a.rows) == _untimed(b.rows)
    ra, rb = a.report.read_text(), b.report.read_text()
    for title in ("Tests", "Runs", "Convergence"):
        assert _section(ra, title) == _section(rb, title), title


def test_update_reports_is_refused_for_smoke_runs(capsys: pytest.CaptureFixture[str]) -> None:
    assert experiments_main(["fig9d", "smoke=true", "--update-reports"]) == 2
    assert "refused with smoke=true" in capsys.readouterr().err


@pytest.mark.process
def test_update_reports_is_refused_with_uncommitted_code(tmp_path: Path) -> None:
    """In a clone with an uncommitted change under pmoloc/, nothing runs and reports/ stays."""
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    (clone / "pmoloc" / "scratch.py").write_text("x = 1\n")
    proc = subprocess.run(
        [sys.executable, "-m", "experiments", "fig9d", "--update-reports"],
        cwd=clone,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "uncommitted changes" in proc.stderr and "pmoloc/scratch.py" in proc.stderr
    assert "--allow-dirty" in proc.stderr
    assert (
        subprocess.run(
            ["git", "status", "--porcelain", "reports"], cwd=clone, capture_output=True, text=True
        ).stdout
        == ""
    )


def _fake_report(
    fid: str,
    source: dict[str, str],
    dirty: str = "no",
    smoke: str = "no",
    directory: Path | None = None,
    depends: dict | None = None,
) -> str:
    """A complete report of ``fid`` (title, summary, a runs-table row per run); with
    ``directory``, also its PNG and dependency record (``depends``: entries of it)."""
    verdict = (
        f"**Finding (inconclusive).** Nowhere: the claim of {fid}."
        if fid in STUDIES
        else f"**Verdict: inconclusive.** Claim tested: the claim of {fid}."
    )
    fig = ENTRIES[fid]
    digest = ""
    if directory is not None:
        (directory / fid).mkdir(parents=True, exist_ok=True)
        shutil.copyfile(ROOT / "reports" / "fig9d" / "fig9d.png", directory / fid / f"{fid}.png")
        dep = {
            "format": runcache.FORMAT,
            "figure": figure_hash(fig),
            "seeds": fig.seeds,
            "overrides": [],
            "modules": {},
            "code": {},
            "conf": {},
            "data": {},
            **(depends or {}),
        }
        text = json.dumps(dep)
        (directory / fid / DEPENDS).write_text(text)
        digest = depends_digest(text)
    grid = (
        [
            "### Conditions: x",
            "",
            "| a \\ b | c |",
            "|---|---|",
            *(f"| {row} | 1 [0, 2] **inconclusive** |" for row, _ in fig.study.rows),
            "",
        ]
        if fig.study is not None
        else []
    )
    return "\n".join(
        [
            f"## {fid}: {fig.title}",
            "",
            "source: " + " ".join(f"{d}={source[d]}" for d in CODE_DIRS),
            f"depends: {digest}",
            f"seeds: 0-{fig.seeds - 1}",
            "generated: now",
            f"dirty: {dirty}",
            f"smoke: {smoke}",
            "",
            "<!-- summary -->",
            verdict,
            "<!-- /summary -->",
            "",
            *grid,
            f"### Runs: over seeds 0-{fig.seeds - 1}",
            "",
            "| run | n | mean err (°) |",
            "|---|---|---|",
            *(f"| {label} | {fig.seeds} | 1.00 |" for label, _ in fig.runs),
            "",
        ]
    )


def test_check_reports_names_stale_dirty_smoke_and_missing_reports(tmp_path: Path) -> None:
    head = tree_ids()
    for fid in ENTRIES:
        (tmp_path / f"{fid}.md").write_text(_fake_report(fid, head, directory=tmp_path))
    assert check_reports(tmp_path) == []
    (tmp_path / "fig3a.md").write_text(
        _fake_report(
            "fig3a",
            head,
            directory=tmp_path,
            depends={"conf": {"conf/plant/gp_surrogate.yaml": "0"}},
        )
    )
    (tmp_path / "fig5.md").write_text(
        _fake_report("fig5", head, dirty="yes (pmoloc/x.py)", directory=tmp_path)
    )
    (tmp_path / "fig6.md").write_text(_fake_report("fig6", head, smoke="yes", directory=tmp_path))
    (tmp_path / "fig9e.md").unlink()
    (tmp_path / "study-cost.md").write_text(
        _fake_report(
            "study-cost",
            head,
            directory=tmp_path,
            depends={
                "modules": {
                    "pmoloc.loop": runcache.module_hash("pmoloc.loop"),
                    "pmoloc.models.gp": "0",
                }
            },
        )
    )
    (tmp_path / "study-ilmpc.md").unlink()
    (tmp_path / "fig7.md").write_text(
        _fake_report("fig7", head, directory=tmp_path, depends={"seeds": 2})
    )
    stale = dict(check_reports(tmp_path))
    assert set(stale) == {"fig3a", "fig5", "fig6", "fig7", "fig9e", "study-cost", "study-ilmpc"}
    assert stale["study-cost"] == "changed since: pmoloc/models/gp.py"
    assert stale["study-ilmpc"] == "no report" and stale["fig9e"] == "no report"
    assert stale["fig3a"] == "changed since: conf/plant/gp_surrogate.yaml"
    assert "uncommitted" in stale["fig5"] and "smoke" in stale["fig6"]
    assert stale["fig7"] == "2 seeds, the figure states 10"


def test_provenance_lines_record_heads_tree_ids() -> None:
    header = parse_header("\n".join(provenance_lines([0, 1, 2], 12.0, 6, smoke=False)))
    recorded = dict(kv.split("=") for kv in header["source"].split())
    assert recorded == tree_ids() and all(len(v) == 40 for v in recorded.values())
    assert header["seeds"] == "0-2" and header["smoke"] == "no"


def test_updating_one_report_keeps_the_other_summary_entries(tmp_path: Path) -> None:
    reports, out = tmp_path / "reports", tmp_path / "out"
    reports.mkdir()
    (out / "fig9d").mkdir(parents=True)
    head = tree_ids()
    for fid in ENTRIES:
        (reports / f"{fid}.md").write_text(_fake_report(fid, head))
    write_summary(reports, all_wall_s=600.0)
    assert "10.0 min" in (reports / "summary.md").read_text()
    new = _fake_report("fig9d", head).replace("inconclusive", "reproduced")
    (out / "fig9d.md").write_text(new)
    (out / "fig9d" / "fig9d.png").write_bytes(b"png")

    class Result:  # what update_reports reads of a FigureResult
        figure, report = FIGURES["fig9d"], out / "fig9d.md"

    update_reports([Result()], out, reports)
    summary = (reports / "summary.md").read_text()
    assert all(f"the claim of {fid}." in summary for fid in ENTRIES)
    assert "| **reproduced** |" in summary
    assert summary.count("| **inconclusive** |") == len(ENTRIES) - 1
    studies = summary.split("## Mechanism studies", 1)[1]
    assert all(f"[{sid}]({sid}.md)" in studies for sid in STUDIES)
    assert "10.0 min" in summary  # the last full run's time is kept
    assert (reports / "fig9d.md").read_text() == new


def test_a_regeneration_from_the_cache_keeps_the_last_full_run_line(tmp_path: Path) -> None:
    """A run of every entry that read its runs from the cache states its own wall time and
    the runs' recorded compute beside the last full run's line, never over it."""
    head = tree_ids()
    for fid in ENTRIES:
        (tmp_path / f"{fid}.md").write_text(_fake_report(fid, head))
    write_summary(tmp_path, all_wall_s=2622.0)  # computed every run: the full run's line
    full = "Last full run (`python -m experiments all`): 43.7 min"
    assert full in (tmp_path / "summary.md").read_text()
    write_summary(tmp_path, all_wall_s=90.0, compute_s=2400.0, cached=500, distinct=500)
    text = (tmp_path / "summary.md").read_text()
    assert full in text
    assert (
        "Last regeneration (`python -m experiments all`): 1.5 min wall time, 500 of 500 "
        "distinct runs read from the run cache" in text
    )
    assert "40.0 min of compute when they were made" in text
    write_summary(tmp_path)  # a run of some entries keeps both lines
    assert full in (tmp_path / "summary.md").read_text()
    assert "Last regeneration" in (tmp_path / "summary.md").read_text()
    write_summary(tmp_path, all_wall_s=600.0)  # a new full run replaces both
    text = (tmp_path / "summary.md").read_text()
    assert "10.0 min" in text and full not in text and "Last regeneration" not in text


def test_a_run_of_every_entry_from_the_cache_states_its_regeneration(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The path of `all --update-reports` on a one-entry project: the first run computes and
    writes the last full run's line; the second reads every run from the cache and adds its
    regeneration line (wall time, cached runs, the runs' recorded compute) beside it."""
    from experiments import runner

    monkeypatch.setattr(runner, "ENTRIES", {"fig9d": ENTRIES["fig9d"]})
    uri = new_store(tmp_path / "mlflow.db")  # what MLflow would create, without its migration
    args = (["fig9d"], ["smoke=true", f"mlflow.tracking_uri={uri}"], tmp_path / "out")
    (first,) = run_figures(*args, seeds=1, jobs=1, cache=tmp_path / "cache")
    assert first.hits == 0 and not first.cached_keys
    assert "Last full run" in (tmp_path / "out" / "summary.md").read_text()
    (again,) = run_figures(*args, seeds=1, jobs=1, cache=tmp_path / "cache")
    assert again.hits == 2 and again.cached_keys == frozenset(first.walls)
    assert again.walls == first.walls  # the recorded wall times, not the time of reading
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "Last full run" in text
    minutes = sum(first.walls.values()) / 60
    assert "2 of 2 distinct runs read from the run cache" in text
    assert f"the runs themselves took {minutes:.1f} min of compute" in text
    reports = tmp_path / "reports"
    update_reports([again], tmp_path / "out", reports, all_wall_s=6.0)
    text = (reports / "summary.md").read_text()
    assert "Last regeneration (`python -m experiments all`): 0.1 min wall time, 2 of 2" in text
    assert "Last full run" not in text  # this reports/ never had a full run


def test_summary_tables_the_verdicts_before_and_now(tmp_path: Path) -> None:
    head = tree_ids()
    for fid in ENTRIES:
        (tmp_path / f"{fid}.md").write_text(_fake_report(fid, head))
    why = "Holm: 1 test(s) with raw p < 0.05 do not survive"
    fig = (
        _fake_report("fig9b", head)
        .replace("**Verdict: inconclusive.**", "**Verdict: inconclusive.** (*underpowered*)")
        .replace(
            "<!-- /summary -->",
            f"\nBefore → now: reproduced → inconclusive — {why}.\n<!-- /summary -->",
        )
    )
    (tmp_path / "fig9b.md").write_text(fig)
    study = (
        _fake_report("study-horizon", head)
        .replace("**Finding (inconclusive).**", "**Finding (mixed).**")
        .replace(
            "<!-- /summary -->",
            "\n**Held-out confirmation: partly replicates.** 1 of the 2 surviving "
            "condition(s) replicate.\n"
            "\nBefore → now: reproduced → mixed — surviving results point "
            "both ways.\n<!-- /summary -->",
        )
    )
    (tmp_path / "study-horizon.md").write_text(study)
    text = write_summary(tmp_path).read_text()
    assert "## Verdicts before → now" in text
    assert f"| [fig9b](fig9b.md) | reproduced | **inconclusive** | {why} |" in text
    assert "| [study-horizon](study-horizon.md) | reproduced | **mixed** | surviving" in text
    assert "| **inconclusive** (*underpowered*) | 0-9 |" in text
    horizon = f"0-{ENTRIES['study-horizon'].seeds - 1}"  # the study's own seeds
    assert (
        f"| **mixed** | partly replicates | {horizon} | Nowhere: the claim of study-horizon. |"
        in text
    )
    assert "| **inconclusive** | – | " in text  # a study report without a held-out stage


def test_committed_reports_are_fresh() -> None:
    """reports/ were generated by HEAD's code (regenerate: python -m experiments all
    --update-reports)."""
    assert check_reports() == []


def test_usage_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert experiments_main(["fig42"]) == 2
    assert "unknown figure id 'fig42'" in capsys.readouterr().err
    assert experiments_main(["fig9d", "seed=3"]) == 2
    assert "use seeds=K" in capsys.readouterr().err
    assert experiments_main(["fig9d", "seeds=0"]) == 2
    assert "seeds must be a whole number" in capsys.readouterr().err
    assert experiments_main(["fig9d", "--allow-dirty"]) == 2
    assert experiments_main(["list"]) == 0
    assert "fig9e" in capsys.readouterr().out
    assert experiments_main(["study-nothing"]) == 2
    assert "study-cost" in capsys.readouterr().err  # the studies are among the choices
    assert experiments_main(["--help"]) == 0
    assert "check-reports" in capsys.readouterr().out
    assert experiments_main(["fig9d", "--frobnicate"]) == 2
    assert "unrecognized arguments: --frobnicate" in capsys.readouterr().err
    assert experiments_main([]) == 2
    assert "no figure id given" in capsys.readouterr().err
    assert experiments_main(["fig9d", "--update-reports", "smoke=true"]) == 2  # options first
    assert "refused with smoke=true" in capsys.readouterr().err
    assert experiments_main(["check-reports", "fig9d"]) == 2  # check-reports takes no ids
    assert "unrecognized arguments: fig9d" in capsys.readouterr().err
    for command in ("list", "check-reports", "run"):
        assert experiments_main([command, "--help"]) == 0
        assert capsys.readouterr().out.startswith("usage: python -m experiments")


@pytest.mark.process
@pytest.mark.parametrize(
    ("module", "words"),
    [
        ("experiments", "--update-reports"),
        ("pmoloc.aggregate", "--tracking-uri"),
        ("pmoloc.tune", "export"),
    ],
)
def test_every_command_answers_help(module: str, words: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", module, "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"usage: python -m {module}") and words in proc.stdout


SWEEPS = sorted(p.stem for p in (CONF_DIR / "sweep").glob("*.yaml"))


@pytest.mark.parametrize("name", SWEEPS)
def test_every_sweep_composes_and_each_member_builds(name: str) -> None:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"sweep={name}"], return_hydra_config=True)
        params = cfg.hydra.sweeper.params
        assert params and cfg.mlflow.experiment == f"sweep-{name}"
        for key, values in params.items():
            for value in str(values).split(","):
                member = compose(
                    config_name="config", overrides=[f"sweep={name}", f"{key}={value}"]
                )
                build_experiment(OmegaConf.to_container(member, resolve=True))


@pytest.mark.parametrize("launcher", ["joblib", "slurm"])
def test_launcher_configs_compose(launcher: str) -> None:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(
            config_name="config",
            overrides=[f"hydra/launcher={launcher}", "sweep=fabrication"],
            return_hydra_config=True,
        )
    target = cfg.hydra.launcher._target_
    assert ("Joblib" if launcher == "joblib" else "SlurmLauncher") in target


def test_a_failed_run_fails_its_figure_without_a_report(tmp_path: Path) -> None:
    uri = new_store(tmp_path / "mlflow.db")
    (res,) = run_figures(
        ["fig7"],
        ["smoke=true", "controller.sigma_c=-1", f"mlflow.tracking_uri={uri}"],
        tmp_path / "out",
        seeds=2,
        jobs=1,
    )
    assert res.claim is None and res.report is None and len(res.failed) == 2
    assert "controller.sigma_c" in res.failed[0]
    assert not (tmp_path / "out" / "fig7.md").exists()
    client = mlflow.MlflowClient(uri)
    (parent,) = client.search_runs([client.get_experiment_by_name("figure-fig7").experiment_id])
    assert (
        parent.info.status == "FAILED"
        and "controller.sigma_c" in parent.data.tags["failure_reason"]
    )
