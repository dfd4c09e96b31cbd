"""Aggregation over seeds (pmoloc/analysis/aggregate/): unit tests on hand-made records, then one
real joblib multirun whose parent run gets the aggregate, reproduced by the entry function of
``python -m pmoloc.aggregate``.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from scipy import stats as st
from shared import Cli, describe, new_store, run_cli
from test_run_cli import ROOT, controller_module

from pmoloc.analysis import aggregate as agg
from pmoloc.integrations.hydra_callbacks import aggregate_sweep
from pmoloc.integrations.sweep_job import child_run_name


def rec(group: str, seed: int | None, status: str = "FINISHED", t: int = 0, **metrics: float):
    return agg.RunRecord(f"{group}-{seed}-{t}", group, seed, status, metrics, start_time=t)


def by_key(result: agg.AggregateResult) -> dict[str, agg.Group]:
    return {g.key: g for g in result.groups}


# ---------------------------------------------------------------- grouping
def test_group_key_drops_seed_mlflow_and_hydra_and_ignores_order() -> None:
    key, seed = agg.group_of(
        "smoke=true controller=pmoloc seed=3 mlflow.experiment=x hydra.launcher.n_jobs=2"
    )
    assert (key, seed) == ("controller=pmoloc smoke=true", 3)
    assert agg.group_of("controller=pmoloc smoke=true seed=4") == (key, 4)
    assert agg.group_of("seed=1") == ("", 1)
    assert agg.group_of("+x=1 reference.values=[1, 2]") == ("+x=1 reference.values=[1, 2]", None)


def test_one_splitting_of_joined_overrides_for_tags_and_run_names() -> None:
    """A value holding the separator stays whole, whether space-joined (the overrides tag) or
    comma-joined (Hydra's override_dirname, the child run names); a deletion is its own."""
    assert agg.split_overrides("reference.values=[50, 70] seed=1 ~plant.unit") == [
        "reference.values=[50, 70]",
        "seed=1",
        "~plant.unit",
    ]
    assert agg.split_overrides("reference.values=[50,70],seed=1,~plant.unit", ",") == [
        "reference.values=[50,70]",
        "seed=1",
        "~plant.unit",
    ]
    assert agg.split_overrides("") == [] and agg.split_overrides(",a=1,", ",") == ["a=1"]
    assert child_run_name("reference.values=[50,70],seed=1,smoke=True", ["seed"]) == (
        "seed=1 | reference.values=[50,70], smoke=True"
    )
    assert child_run_name("a=1,b=2", []) == "a=1, b=2"
    keep = [
        "mlflow.tracking_uri=x",
        "hydra.sweep.dir=y",
        "hydra/launcher=joblib",
        "+seed=1",
        "~mlflow.experiment",
        "controller=pilco",
    ]
    assert [o for o in keep if not agg.is_bookkeeping(o)] == ["+seed=1", "controller=pilco"]


def fake_run(name: str, tags: dict, params: dict, metrics: dict, status: str = "FINISHED"):
    info = SimpleNamespace(run_id=name, run_name=name, status=status, start_time=1)
    return SimpleNamespace(
        info=info, data=SimpleNamespace(tags=tags, params=params, metrics=metrics)
    )


def test_record_of_prefers_the_overrides_tag_then_label_then_the_run_name() -> None:
    metrics = {
        "mean_tracking_error": 2.0,
        "tracking_error": 9.0,
        "iteration_model_time_s": 1.0,
        "relative_error": 0.1,
        "num_data": 40.0,
        "converged": 1.0,
    }
    r = agg.record_of(fake_run("x", {agg.OVERRIDES_TAG: "seed=2 controller=ilmpc"}, {}, metrics))
    assert (r.group, r.seed) == ("controller=ilmpc", 2)
    assert r.metrics == {"mean_tracking_error": 2.0, "converged": 1.0}  # per-iteration ones out
    r = agg.record_of(fake_run("fig9a PMOLOC", {"label": "PMOLOC"}, {"seed": "5"}, {}))
    assert (r.group, r.seed) == ("PMOLOC", 5)
    r = agg.record_of(fake_run("controller.error_gain=0.05,seed=1,smoke=True", {}, {}, {}))
    assert (r.group, r.seed) == ("controller.error_gain=0.05 smoke=True", 1)
    r = agg.record_of(fake_run("pmoloc-A-seed7", {}, {"seed": "7"}, {}))
    assert (r.group, r.seed) == ("pmoloc-A", 7)


# ---------------------------------------------------------------- statistics
def test_groups_have_n_mean_and_t_ci_and_failed_runs_are_counted_not_averaged() -> None:
    values = [1.0, 2.0, 4.0]
    records = [rec("a=1", s, score=v) for s, v in enumerate(values)]  # no range: a t CI
    records += [rec("a=1", 3, "FAILED", score=1000.0), rec("a=1", 4, "KILLED")]
    g = by_key(agg.aggregate(records))["a=1"]
    assert (g.runs, g.failed, g.seeds) == (5, 2, [0, 1, 2, 3, 4])
    s = g.stats["score"]
    mean, sem = sum(values) / 3, st.sem(values)
    half = st.t.ppf(0.975, 2) * sem
    assert s.n == 3 and math.isclose(s.mean, mean)
    assert math.isclose(s.ci_low, mean - half) and math.isclose(s.ci_high, mean + half)


def test_intervals_keep_to_the_metric_range() -> None:
    """A rate's CI is Clopper-Pearson's inside [0, 1]; errors and times get the log-normal
    (modified Cox) CI, above 0; with a 0 among the times, the bootstrap's, inside [min, max]."""
    times, errors = [0.05, 0.4, 2.5], [1.0, 2.0, 4.0]
    runs = enumerate(zip([1, 1, 0], times, errors, strict=True))
    records = [
        rec("a=1", s, converged=c, compute_time_s=t, mean_tracking_error=e) for s, (c, t, e) in runs
    ]
    records += [rec("a=2", s, compute_time_s=t) for s, t in enumerate([0.0, 0.3, 0.9])]
    groups = by_key(agg.aggregate(records))
    rate = groups["a=1"].stats["converged"]
    exact = st.binomtest(2, 3).proportion_ci(0.95, method="exact")
    assert math.isclose(rate.mean, 2 / 3) and (rate.ci_low, rate.ci_high) == (exact.low, exact.high)
    assert 0 < rate.ci_low < rate.mean < rate.ci_high < 1
    t_low = st.t.interval(0.95, 2, loc=sum(times) / 3, scale=st.sem(times))[0]
    assert t_low < 0  # what the t CI said: a negative compute time
    for name, xs in (("compute_time_s", times), ("mean_tracking_error", errors)):
        s = groups["a=1"].stats[name]
        y = [math.log(x) for x in xs]
        m, v = sum(y) / 3, st.tvar(y)
        half = st.t.ppf(0.975, 2) * math.sqrt(v / 3 + v**2 / 4)
        assert math.isclose(s.ci_low, math.exp(m + v / 2 - half), rel_tol=1e-12)
        assert math.isclose(s.ci_high, math.exp(m + v / 2 + half), rel_tol=1e-12)
        assert 0 < s.ci_low < s.mean < s.ci_high
    coverage = agg.describe_metric("model_coverage95_mean", [0.75, 0.8, 1.0])
    assert st.t.interval(0.95, 2, loc=coverage.mean, scale=st.sem([0.75, 0.8, 1.0]))[1] > 1
    assert 0.75 <= coverage.ci_low < coverage.mean < coverage.ci_high <= 1.0
    overshoot = agg.describe_metric("overshoot_pct", [0.0, 1.0, 20.0])  # t: [-26, 40]
    assert 0.0 <= overshoot.ci_low < overshoot.mean < overshoot.ci_high <= 20.0
    zero = groups["a=2"].stats["compute_time_s"]
    assert 0.0 <= zero.ci_low < zero.mean < zero.ci_high <= 0.9
    md = agg.aggregate(records).to_markdown()
    assert "| converged | a=1 | 3 | 0.6667 | 0.5774 | [0.0943, 0.9916] | Clopper-Pearson |" in md
    (row,) = [line for line in md.splitlines() if line.startswith("| compute_time_s | a=2 |")]
    assert row.endswith("| bootstrap |"), row  # a 0 s among them: no logarithm


def test_a_wilcoxon_p_at_its_floor_gets_a_note() -> None:
    records = [rec("m=a", s, mean_tracking_error=1.0 + s) for s in range(3)]
    records += [rec("m=b", s, mean_tracking_error=2.0 + 1.1 * s) for s in range(3)]
    result = agg.aggregate(records)
    (pair,) = result.pairs
    assert pair.comparison.p_value == 0.25 and pair.comparison.verdict == "less"
    md = result.to_markdown()
    assert "| 0.25 † |" in md and "n = 3: smallest possible p is 0.25" in md
    records += [rec("m=a", s, mean_tracking_error=1.0 + s) for s in range(3, 8)]
    records += [rec("m=b", s, mean_tracking_error=2.0 + s * (-1) ** s) for s in range(3, 8)]
    md = agg.aggregate(records).to_markdown()  # n = 8, signs mixed: no floor, no note
    assert "†" not in md and "smallest possible p" not in md


def test_a_metric_missing_on_some_runs_counts_only_where_present() -> None:
    records = [
        rec("a=1", 0, mean_tracking_error=1.0, converged=1.0, converged_iteration=2.0),
        rec("a=1", 1, mean_tracking_error=2.0, converged=0.0),
        rec("a=1", 2, mean_tracking_error=3.0, converged=1.0, converged_iteration=1.0),
    ]
    result = agg.aggregate(records)
    g = result.groups[0]
    assert g.stats["converged_iteration"].n == 2 and g.stats["converged"].n == 3
    assert math.isclose(g.stats["converged"].mean, 2 / 3)
    row = result.rows()[0]
    assert row["converged_iteration.n"] == 2 and row["mean_tracking_error.n"] == 3
    assert result.metrics()[:2] == ["mean_tracking_error", "converged"]


def test_pairs_only_between_groups_sharing_seeds_and_paired_by_seed() -> None:
    a = {0: 1.0, 1: 2.0, 2: 5.0}
    records = [rec("m=a", s, t=s, mean_tracking_error=v) for s, v in a.items()]
    # b: each seed 0.5 worse, logged in another order; misaligned, the differences would vary
    records += [rec("m=b", s, t=10 - s, mean_tracking_error=a[s] + 0.5) for s in (2, 0, 1)]
    records += [rec("m=c", s, mean_tracking_error=1.0) for s in (7, 8)]  # no shared seed
    records += [rec("m=d", 0, mean_tracking_error=1.0)]  # one shared seed: too few to pair
    result = agg.aggregate(records)
    pairs = [(p.metric, p.a, p.b) for p in result.pairs]
    assert pairs == [("mean_tracking_error", "m=a", "m=b")]
    c = result.pairs[0].comparison
    assert c.n == 3 and math.isclose(c.mean_diff, -0.5) and c.std_diff == 0.0
    # every seed exactly 0.5 worse: zero spread decides nothing (no certainty from no variance)
    assert (c.wins, c.losses, c.verdict) == (3, 0, "inconclusive")


def test_the_later_run_of_a_seed_is_paired_and_nan_values_are_not() -> None:
    records = [rec("m=a", s, mean_tracking_error=1.0) for s in (0, 1, 2)]
    records += [rec("m=b", 0, t=1, mean_tracking_error=9.0), rec("m=b", 0, t=2, final=0.0)]
    records += [rec("m=b", 0, t=3, mean_tracking_error=2.0)]
    records += [rec("m=b", 1, mean_tracking_error=2.0), rec("m=b", 2, mean_tracking_error=math.nan)]
    result = agg.aggregate(records)
    c = result.pairs[0].comparison
    assert c.n == 2 and math.isclose(c.mean_diff, -1.0)
    assert by_key(result)["m=b"].stats["mean_tracking_error"].n == 3  # all finite, NaN dropped


def test_markdown_csv_and_files(tmp_path: Path) -> None:
    # y is worse by 1.0, 1.1, 1.2 at seeds 0-2: a spread, so the paired CI can decide
    records = [
        rec(
            f"c={c} smoke=true",
            s,
            mean_tracking_error=s + k * (1 + 0.1 * s),
            compute_time_s=0.1 * k,
        )
        for k, c in enumerate("xy")
        for s in range(3)
    ]
    result = agg.aggregate(records)
    assert result.common == ["smoke=true"] and [g.label for g in result.groups] == ["c=x", "c=y"]
    md = result.to_markdown()
    assert "smoke=true" in md and "| c=x | 3 | 0 | 0, 1, 2 |" in md
    assert "Paired comparisons" in md and "| less |" in md
    paths = result.write(tmp_path)
    assert {p.name for p in paths} == {
        "aggregate.csv",
        "aggregate_pairs.csv",
        "aggregate.md",
        "aggregate.png",
    }
    rows = list(csv.DictReader(io.StringIO((tmp_path / "aggregate.csv").read_text())))
    assert [r["group"] for r in rows] == ["c=x smoke=true", "c=y smoke=true"]
    assert rows[1]["mean_tracking_error.mean"] == "2.1"  # (1 + 2.1 + 3.2) / 3
    pairs = list(csv.DictReader(io.StringIO((tmp_path / "aggregate_pairs.csv").read_text())))
    assert {p["metric"] for p in pairs} == {"mean_tracking_error", "compute_time_s"}
    assert (tmp_path / "aggregate.png").read_bytes()[:4] == b"\x89PNG"


def test_empty_and_single_groups_render() -> None:
    result = agg.aggregate([rec("", 0, "FAILED"), rec("", 1, mean_tracking_error=1.0)])
    assert result.groups[0].label == "default" and result.pairs == []
    assert "No two groups share" in result.to_markdown()
    agg.figure(result)
    assert agg.aggregate([rec("a", 0, "FAILED")]).to_csv().startswith("group,")


# ---------------------------------------------------------------- one real multirun
@pytest.fixture(scope="module")
def sweep(joblib_multirun: Cli) -> Cli:
    """The shared joblib multirun (``conftest.py``): PMOLOC and ILMPC, seeds 0-2, smoke."""
    return joblib_multirun


@pytest.fixture
def own_sweep(sweep: Cli, tmp_path: Path) -> Cli:
    """A copy of the sweep's store for a test that writes to it (the shared one is only read)."""
    db = tmp_path / "own" / "mlflow.db"
    db.parent.mkdir()
    with sqlite3.connect(sweep.db) as src, sqlite3.connect(db) as dst:
        src.backup(dst)
    return Cli(sweep.proc, sweep.tmp, db, sweep.out)


def parent_of(cli: Cli):
    (parent,) = [r for r in cli.runs() if r.data.tags.get("sweep") == "true"]
    return parent


def stats_of(csv_text: str) -> dict[str, tuple]:
    """group -> (runs, failed, and n/mean/ci of the tracking errors), from aggregate.csv."""
    cols = [
        f"{m}.{f}"
        for m in ("mean_tracking_error", "final_tracking_error")
        for f in ("n", "mean", "ci_low", "ci_high")
    ]
    return {
        r["group"]: (r["runs"], r["failed"], *(r[c] for c in cols))
        for r in csv.DictReader(io.StringIO(csv_text))
    }


def test_multirun_parent_gets_the_aggregate(sweep: Cli, tmp_path: Path) -> None:
    parent, client = parent_of(sweep), sweep.client()
    pid = parent.info.run_id
    assert parent.info.status == "FINISHED" and "aggregate_error" not in parent.data.tags
    children = [r for r in sweep.runs() if r.data.tags.get("mlflow.parentRunId") == pid]
    assert len(children) == 6
    for r in children:
        tag = r.data.tags[agg.OVERRIDES_TAG]
        assert f"seed={r.data.params['seed']}" in tag and "controller=" in tag
        assert "mlflow." not in tag and "hydra" not in tag
    names = {a.path for a in client.list_artifacts(pid)}
    assert {"aggregate.csv", "aggregate.md", "aggregate.png", "aggregate_pairs.csv"} <= names
    got = Path(client.download_artifacts(pid, "aggregate.csv", str(tmp_path)))
    rows = {r["group"]: r for r in csv.DictReader(io.StringIO(got.read_text()))}
    # the sweeper normalises the overrides it expands (smoke=True)
    assert {g.lower() for g in rows} == {
        "controller=ilmpc smoke=true",
        "controller=pmoloc smoke=true",
    }
    for group, row in rows.items():
        assert (row["runs"], row["failed"], row["mean_tracking_error.n"]) == ("3", "0", "3")
        assert row["seeds"] == "0 1 2"
        mine = [
            r.data.metrics["mean_tracking_error"]
            for r in children
            if agg.group_of(r.data.tags[agg.OVERRIDES_TAG])[0] == group
        ]
        assert math.isclose(float(row["mean_tracking_error.mean"]), sum(mine) / 3)
        assert float(row["mean_tracking_error.ci_low"]) <= float(row["mean_tracking_error.mean"])
    pairs = Path(client.download_artifacts(pid, "aggregate_pairs.csv", str(tmp_path)))
    pairs_rows = list(csv.DictReader(io.StringIO(pairs.read_text())))
    for metric in ("mean_tracking_error", "final_tracking_error"):
        (row,) = [p for p in pairs_rows if p["metric"] == metric]
        # the sweep said controller=pmoloc,ilmpc: pmoloc − ilmpc, not alphabetical
        assert (row["a"].lower(), row["b"].lower(), row["n"]) == (
            "controller=pmoloc smoke=true",
            "controller=ilmpc smoke=true",
            "3",
        )
        assert row["verdict"] in ("less", "greater", "inconclusive")
    md = Path(client.download_artifacts(pid, "aggregate.md", str(tmp_path))).read_text()
    assert "controller=ilmpc" in md and "Paired comparisons" in md
    png = Path(client.download_artifacts(pid, "aggregate.png", str(tmp_path)))
    assert png.read_bytes()[:4] == b"\x89PNG"
    metrics = client.get_run(pid).data.metrics
    assert "controller pmoloc/mean_tracking_error mean" in metrics
    assert "controller ilmpc/compute_time_s ci_low" in metrics


def test_multirun_ends_with_its_answer(sweep: Cli) -> None:
    """The sweep's last lines: the parent run id, where the files are, the aggregate table and
    the paired comparisons; aggregate.md/.csv in the sweep folder, as MLflow has them."""
    pid, client = parent_of(sweep).info.run_id, sweep.client()
    out = sweep.proc.stdout
    head = f"MLflow parent run {pid} (sweep folder {sweep.out})"
    assert head in out, describe(sweep)
    answer = out[out.index(head) :]
    assert "[job " not in answer  # nothing of a job after it: the answer ends the output
    assert f"python -m pmoloc.aggregate {pid} --tracking-uri {sweep.uri}" in answer
    md = (sweep.out / "aggregate.md").read_text()
    assert answer.rstrip().endswith(md.rstrip())  # printed whole, last
    logged = Path(client.download_artifacts(pid, "aggregate.md", str(sweep.tmp / "md")))
    assert md == logged.read_text()
    logged = Path(client.download_artifacts(pid, "aggregate.csv", str(sweep.tmp / "csv")))
    assert (sweep.out / "aggregate.csv").read_text() == logged.read_text()
    assert "| controller=pmoloc | 3 | 0 | 0, 1, 2 |" in answer
    paired = answer[answer.index("### Paired comparisons") :].splitlines()
    (row,) = [line for line in paired if line.startswith("| mean_tracking_error |")]
    assert row.split(" | ")[1:3] == ["controller=pmoloc", "controller=ilmpc"], row
    assert "6 of 6 jobs finished" in sweep.proc.stderr


def test_cli_reproduces_the_aggregate_from_the_store(sweep: Cli, tmp_path: Path, capsys) -> None:
    """``python -m pmoloc.aggregate``'s entry function, in this process: what it computes
    from the store (its one-line refusals and exit statuses: the test below)."""
    pid, client = parent_of(sweep).info.run_id, sweep.client()
    logged = client.download_artifacts(pid, "aggregate.csv", str(tmp_path / "logged"))
    expected = stats_of(Path(logged).read_text())
    capsys.readouterr()
    code = agg.main(
        [pid, "--no-log", "--out", str(tmp_path / "by_id"), "--tracking-uri", sweep.uri]
    )
    assert code == 0, capsys.readouterr().err
    assert stats_of((tmp_path / "by_id" / "aggregate.csv").read_text()) == expected
    assert (tmp_path / "by_id" / "aggregate.png").is_file()
    capsys.readouterr()
    code = agg.main(["runs", "--out", str(tmp_path / "by_exp"), "--tracking-uri", sweep.uri])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert stats_of((tmp_path / "by_exp" / "aggregate.csv").read_text()) == expected
    assert "| controller=pmoloc | 3 | 0 |" in out and "Paired comparisons" in out


def test_cli_errors_are_one_line_exit_2(own_sweep: Cli, tmp_path: Path, capsys) -> None:
    sweep = own_sweep
    sweep.client().create_experiment("empty")
    for target, words in [
        ("no-such-experiment", "no experiment named"),
        ("0" * 32, "no run or experiment"),
        ("empty", "no runs to aggregate"),
    ]:
        assert agg.main([target, "--tracking-uri", sweep.uri, "--out", str(tmp_path)]) == 2
        err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
        assert len(err) == 1 and words in err[0], err
    missing = f"sqlite:///{tmp_path / 'none.db'}"
    assert agg.main(["runs", "--tracking-uri", missing]) == 2
    assert "no MLflow store" in capsys.readouterr().err
    assert not (tmp_path / "none.db").exists()
    with pytest.raises(SystemExit) as exc:
        agg.main(["--help"])
    assert exc.value.code == 0 and "--no-log" in capsys.readouterr().out


def test_a_failing_aggregate_warns_and_tags_the_parent(own_sweep: Cli, caplog) -> None:
    sweep = own_sweep
    client = sweep.client()
    exp = client.get_experiment_by_name("runs").experiment_id
    lone = client.create_run(exp, tags={"sweep": "true"}).info.run_id  # a parent without jobs
    with caplog.at_level(logging.WARNING):
        aggregate_sweep(sweep.uri, lone)  # does not raise
    assert "no child runs" in caplog.text and len(caplog.records) == 1
    assert "no child runs" in client.get_run(lone).data.tags["aggregate_error"]
    client.delete_run(lone)


@pytest.mark.process
@pytest.mark.parametrize("launcher", ["basic", "submitit_local"])
def test_other_launchers_aggregate_too(launcher: str, tmp_path: Path) -> None:
    """The sequential launcher (jobs in the launching process) and submitit's local executor
    (SLURM's code path without the scheduler: each job its own process) aggregate alike."""
    extra = ["hydra.launcher.timeout_min=10"] if launcher == "submitit_local" else []
    cli = run_cli(
        tmp_path,
        "-m",
        "seed=0,1",
        "smoke=true",
        f"hydra/launcher={launcher}",
        *extra,
        out_key="hydra.sweep.dir",
    )
    assert cli.proc.returncode == 0, describe(cli)
    parent = parent_of(cli)
    assert parent.info.status == "FINISHED" and "aggregate_error" not in parent.data.tags
    got = Path(cli.client().download_artifacts(parent.info.run_id, "aggregate.csv", str(tmp_path)))
    (row,) = csv.DictReader(io.StringIO(got.read_text()))
    assert (row["runs"], row["failed"], row["seeds"]) == ("2", "0", "0 1")
    assert row["mean_tracking_error.n"] == "2"
    children = [r for r in cli.runs() if r.data.tags.get("mlflow.parentRunId")]
    assert len(children) == 2 and all(r.info.status == "FINISHED" for r in children)
    assert all(f"hydra/launcher={launcher}" in r.data.tags["command"] for r in children)


# ---------------------------------------------------------------- submitit, really run
SUBMITIT = ("hydra/launcher=submitit_local", "hydra.launcher.timeout_min=10")


def children_of(cli: Cli, parent) -> list:
    kids = [r for r in cli.runs() if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    return sorted(kids, key=lambda r: int(r.data.tags["pmoloc.job"]))


def submitit_jobs(sweep_dir: Path) -> dict[str, str]:
    """submitit job id (the local executor: the job's process id) -> that job's stdout."""
    folder = sweep_dir / ".submitit"
    return {
        d.name: (d / f"{d.name}_0_log.out").read_text()
        for d in folder.iterdir()
        if d.name.isdigit()
    }


@pytest.mark.process
def test_a_submitit_job_that_fails_is_a_failed_child_and_the_rest_aggregate(
    tmp_path: Path,
) -> None:
    """submitit's local executor (each job its own process, as on SLURM): the invalid job is a
    FAILED child with its reason, the parent FAILED with the counts, the aggregate over the
    job that finished, exit 1 with one summary line."""
    cli = run_cli(
        tmp_path,
        "-m",
        "controller.sigma_c=0.1,-1",
        "smoke=true",
        *SUBMITIT,
        out_key="hydra.sweep.dir",
    )
    assert cli.proc.returncode == 1, describe(cli)
    jobs = submitit_jobs(cli.out)  # two processes, each printed its own job's lines
    assert len(jobs) == 2, jobs
    assert sorted("[job 0]" in out for out in jobs.values()) == [False, True]  # job 1: refused
    parent = parent_of(cli)
    children = children_of(cli, parent)
    assert [r.data.tags["pmoloc.job"] for r in children] == ["0", "1"]
    assert [r.info.status for r in children] == ["FINISHED", "FAILED"]
    assert "controller.sigma_c: must be > 0" in children[1].data.tags["failure_reason"]
    assert children[1].data.tags["pmoloc.overrides"].startswith("controller.sigma_c=-1")
    assert all("hydra/launcher=submitit_local" in r.data.tags["command"] for r in children)
    assert parent.info.status == "FAILED"
    m = parent.data.metrics
    assert (m["jobs"], m["jobs_finished"], m["jobs_failed"], m["jobs_killed"]) == (2, 1, 1, 0)
    assert parent.data.tags["sweep_summary"].startswith("1 of 2 jobs finished, 1 failed: job 1 ")
    assert "aggregate_error" not in parent.data.tags
    got = Path(cli.client().download_artifacts(parent.info.run_id, "aggregate.csv", str(tmp_path)))
    rows = {r["group"].split()[0]: r for r in csv.DictReader(io.StringIO(got.read_text()))}
    assert {g: (r["runs"], r["failed"], r["mean_tracking_error.n"]) for g, r in rows.items()} == {
        "controller.sigma_c=0.1": ("1", "0", "1"),
        "controller.sigma_c=-1": ("1", "1", "0"),
    }
    assert [ln for ln in cli.proc.stderr.splitlines() if "jobs finished" in ln] == [
        parent.data.tags["sweep_summary"]
    ]
    assert "Traceback" not in cli.proc.stderr


#: a controller that, at its first decision, writes its process id to $STALL_PID_FILE and
#: waits: a job hung mid-run, for the test to kill
STALL = controller_module(
    "Stall",
    imports="import os\nimport time\nfrom pathlib import Path",
    act="""
path = Path(os.environ["STALL_PID_FILE"])
path.with_suffix(".tmp").write_text(str(os.getpid()))
path.with_suffix(".tmp").rename(path)
time.sleep(600)
return 0.0
""",
)


@pytest.mark.slow
@pytest.mark.process
def test_a_submitit_job_killed_mid_run_is_never_left_running(tmp_path: Path) -> None:
    """SIGKILL of a job's process mid-run (what a SLURM time limit or OOM killer does).

    Job 0 runs normally; job 1 stalls at its first decision and is killed once job 0's run has
    finished (so the order of events is fixed). submitit's own launcher would raise
    ``UncompletedJobError`` for the dead job and Hydra would skip ``on_multirun_end``; the
    project's launchers (:mod:`hydra_plugins.pmoloc_launchers`) record it: one warning line,
    the killed job's child run ends FAILED with a reason, not RUNNING; the parent FAILED with
    the counts and the aggregate of the job that finished; no run left RUNNING; no traceback.
    """
    import mlflow

    (tmp_path / "stall.py").write_text(STALL)
    pid_file, db, sweep = tmp_path / "job.pid", tmp_path / "m.db", tmp_path / "sweep"
    new_store(db, cwd=ROOT)  # a fresh store (a copy of the session's)
    drop = ("MLFLOW_TRACKING_URI", "HYDRA_FULL_ERROR")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(PYTHONPATH=str(tmp_path), STALL_PID_FILE=str(pid_file))
    cmd = [
        sys.executable,
        "run.py",
        "-m",
        "controller._target_=pmoloc.config.builders.pmoloc.build_pmoloc,stall.Stall",
        "smoke=true",
        *SUBMITIT,
        f"mlflow.tracking_uri=sqlite:///{db}",
        f"hydra.sweep.dir={sweep}",
    ]
    with open(tmp_path / "stdout", "w") as fo, open(tmp_path / "stderr", "w") as fe:
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=fo, stderr=fe, text=True)
    try:
        deadline = time.monotonic() + 300

        def job0_finished() -> bool:
            if not db.exists():
                return False
            client = mlflow.MlflowClient(f"sqlite:///{db}")
            try:
                runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
            except Exception:  # the schema is still being created
                return False
            return any(
                r.data.tags.get("pmoloc.job") == "0" and r.info.status == "FINISHED" for r in runs
            )

        while not (pid_file.exists() and job0_finished()):
            assert proc.poll() is None and time.monotonic() < deadline, (
                tmp_path / "stderr"
            ).read_text()
            time.sleep(0.5)
        job_pid = int(pid_file.read_text())
        assert job_pid != proc.pid  # the job runs in a process of its own
        os.kill(job_pid, signal.SIGKILL)
        proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = (tmp_path / "stderr").read_text()
    cli = Cli(subprocess.CompletedProcess(cmd, proc.returncode, "", err), tmp_path, db, sweep)
    assert proc.returncode == 1, describe(cli)
    parent = parent_of(cli)
    children = children_of(cli, parent)
    assert [r.info.status for r in children] == ["FINISHED", "FAILED"], describe(cli)
    assert children[1].data.tags["failure_reason"].strip()
    assert [r for r in cli.runs() if r.info.status in ("RUNNING", "SCHEDULED")] == []
    assert parent.info.status == "FAILED"
    m = parent.data.metrics
    assert (m["jobs"], m["jobs_finished"], m["jobs_failed"]) == (2, 1, 1)
    summary = [ln for ln in err.splitlines() if "jobs finished" in ln]
    assert summary and summary[-1].startswith("1 of 2 jobs finished, 1 failed: job 1 "), err
    assert "ended without a result" in err and "Traceback" not in err, err
    assert "aggregate.csv" in {a.path for a in cli.client().list_artifacts(parent.info.run_id)}
