"""Optuna tuning (pmoloc/integrations/tune.py, hydra_plugins/pmoloc_optuna): real sweeps through
run.py.

One study of smoke trials in a temporary MLflow store and optuna storage: the hand-set point and
a constructed bad point enqueued first (the bad one is pruned: median pruner with one startup
trial), then TPE; its best parameters, trials table and plots reach the sweep's parent run; a
second sweep continues the same study; ``python -m pmoloc.tune export`` writes a
tuning block;
bad input is one error line and exit 1.
"""

from __future__ import annotations

import csv
import io
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from shared import new_store, run_in_process

ROOT = Path(__file__).resolve().parents[1]
BAD = {"controller.sigma_c": 0.01, "controller.error_gain": 0.5}  # far from the hand-set 0.1/0.1


def run_py(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("MLFLOW_TRACKING_URI", None)
    return subprocess.run(
        [sys.executable, "run.py", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def tune_sweep(tmp: Path, name: str, trials: int, *extra: str) -> subprocess.CompletedProcess:
    bad = ",".join(f"{k}:{v}" for k, v in BAD.items())
    enqueue = f"[{{controller.sigma_c:0.1,controller.error_gain:0.1}},{{{bad}}}]"
    return run_py(
        "-m",
        "+tune=pmoloc",
        "hydra/sweeper=optuna",
        "smoke=true",
        "actuator=A",
        f"tune.trials={trials}",
        "tune.seeds=[1000,1001]",
        f"tune.enqueue={enqueue}",
        "tune.pruner.n_startup_trials=1",
        "tune.pruner.n_warmup_steps=1",
        f"mlflow.tracking_uri=sqlite:///{tmp / 'mlflow.db'}",
        f"hydra.sweep.dir={tmp / name}",
        *extra,
    )


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("tune")
    new_store(tmp / "mlflow.db", cwd=ROOT)  # a fresh store (a copy of the session's)
    proc = tune_sweep(tmp, "first", 3)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (tmp / "first.stdout").write_text(proc.stdout)
    return tmp


def load(tmp: Path):
    from pmoloc.integrations.tune import load_study

    return load_study("pmoloc-A", f"sqlite:///{tmp / 'optuna.db'}")


def client_of(tmp: Path):
    import mlflow

    return mlflow.MlflowClient(f"sqlite:///{tmp / 'mlflow.db'}")


def parent_of(tmp: Path, name: str):
    client = client_of(tmp)
    return client, client.get_run((tmp / name / "mlflow_parent_run_id").read_text().strip())


def test_study_beside_mlflow_db_with_seeded_trials(study_dir: Path) -> None:
    study = load(study_dir)
    assert (study_dir / "optuna.db").is_file()  # tune.storage null: beside mlflow.db
    states = [t.state.name for t in study.trials]
    assert len(states) == 3
    assert study.trials[0].params == {"controller.sigma_c": 0.1, "controller.error_gain": 0.1}
    assert states[0] == "COMPLETE"
    # every trial ran its seeds in order: one step per control iteration (3 smoke iterations)
    assert sorted(study.trials[0].intermediate_values) == list(range(6))
    assert study.trials[0].user_attrs["seeds"] == [1000, 1001]
    # the value is the mean over the seeds of the runs' mean tracking error
    client = client_of(study_dir)
    _, parent = parent_of(study_dir, "first")
    kids = client.search_runs(
        [parent.info.experiment_id], f"tags.mlflow.parentRunId = '{parent.info.run_id}'"
    )
    trial0 = [r for r in kids if "tune.trial=0" in r.data.tags["pmoloc.overrides"]]
    assert len(trial0) == 2
    mean = sum(r.data.metrics["mean_tracking_error"] for r in trial0) / 2
    assert study.trials[0].value == pytest.approx(mean, rel=1e-5)  # MLflow rounds
    assert study.trials[0].intermediate_values[5] == pytest.approx(mean, rel=1e-5)


def test_constructed_bad_trial_is_pruned(study_dir: Path) -> None:
    study = load(study_dir)
    bad = study.trials[1]
    assert bad.params == BAD
    assert bad.state.name == "PRUNED"
    step = bad.user_attrs["pruned_at_step"]
    assert step >= 1 and max(bad.intermediate_values) == step  # stopped at that iteration
    client = client_of(study_dir)
    _, parent = parent_of(study_dir, "first")
    kids = client.search_runs(
        [parent.info.experiment_id], f"tags.mlflow.parentRunId = '{parent.info.run_id}'"
    )
    runs = [r for r in kids if "tune.trial=1" in r.data.tags["pmoloc.overrides"]]
    if step < 3:  # pruned during the first seed: the second seed never ran
        assert len(runs) == 1
    pruned = [r for r in runs if "optuna.pruned" in r.data.tags]
    assert len(pruned) == 1 and pruned[0].info.status == "FINISHED"
    assert pruned[0].data.tags["optuna.pruned"] == str(step)
    assert "failure_reason" not in pruned[0].data.tags


def test_best_parameters_reach_the_parent_run(study_dir: Path) -> None:
    study = load(study_dir)
    best = min((t for t in study.trials if t.state.name == "COMPLETE"), key=lambda t: t.value)
    client, parent = parent_of(study_dir, "first")
    assert parent.info.status == "FINISHED"
    assert parent.data.tags["optuna.study"] == "pmoloc-A"
    params = {k: v for k, v in parent.data.params.items() if k.startswith("best.")}
    assert params == {f"best.{k}": str(v) for k, v in best.params.items()}
    m = parent.data.metrics
    assert m["best_value"] == pytest.approx(best.value)
    assert m["best_trial"] == best.number
    assert (m["trials"], m["trials_pruned"]) == (
        3,
        sum(t.state.name == "PRUNED" for t in study.trials),
    )
    arts = {a.path for a in client.list_artifacts(parent.info.run_id, "optuna")}
    assert arts == {
        f"optuna/{n}"
        for n in ("trials.csv", "tuning.yaml", "optimization_history.png", "param_importances.png")
    }
    local = Path(client.download_artifacts(parent.info.run_id, "optuna/trials.csv"))
    rows = list(csv.DictReader(io.StringIO(local.read_text())))
    assert [r["state"] for r in rows] == [t.state.name for t in study.trials]
    assert "best trial" in (study_dir / "first.stdout").read_text()


def study_id(tmp: Path) -> int:
    """The id of the study ``pmoloc-A`` in the optuna storage of ``tmp``."""
    from optuna.storages import RDBStorage

    return RDBStorage(f"sqlite:///{tmp / 'optuna.db'}").get_study_id_from_name("pmoloc-A")


def test_same_study_continues(study_dir: Path) -> None:
    before = load(study_dir)
    first, trials = study_id(study_dir), [t.params for t in before.trials]  # a snapshot
    proc = tune_sweep(study_dir, "second", 1)
    assert proc.returncode == 0, proc.stderr[-3000:]
    after = load(study_dir)
    assert study_id(study_dir) == first
    assert len(after.trials) == len(trials) + 1  # and no re-enqueued hand-set point
    assert [t.params for t in after.trials[: len(trials)]] == trials
    assert after.trials[-1].state.name in ("COMPLETE", "PRUNED")
    _, parent = parent_of(study_dir, "second")
    assert parent.data.metrics["trials"] == 4


def test_export_writes_a_tuning_block(study_dir: Path, tmp_path: Path) -> None:
    from pmoloc.integrations.tune_results import main

    out = tmp_path / "B_tuning.yaml"
    storage = f"storage=sqlite:///{study_dir / 'optuna.db'}"
    assert main(["export", "pmoloc-A", "actuator=A", storage, f"out={out}"]) == 0
    block = yaml.safe_load(out.read_text())
    hand = yaml.safe_load((ROOT / "conf/actuator/A.yaml").read_text())["tuning"]
    assert set(block) == {"tuning"} and set(block["tuning"]) == set(hand)
    study = load(study_dir)
    best = min((t for t in study.trials if t.state.name == "COMPLETE"), key=lambda t: t.value)
    for key in ("sigma_c", "error_gain"):
        assert block["tuning"][key] == pytest.approx(best.params[f"controller.{key}"], rel=1e-3)
    assert block["tuning"]["num_candidates"] == hand["num_candidates"]  # not searched: kept
    # the block composes: the values are what a run with them would use
    v = block["tuning"]
    proc = run_in_process(
        tmp_path,
        "--cfg",
        "job",
        "--resolve",
        f"actuator.tuning.sigma_c={v['sigma_c']}",
        f"actuator.tuning.error_gain={v['error_gain']}",
    ).proc
    assert proc.returncode == 0, proc.stderr
    ctrl = yaml.safe_load(proc.stdout)["controller"]
    assert (ctrl["sigma_c"], ctrl["error_gain"]) == (v["sigma_c"], v["error_gain"])


def test_export_bad_input_is_one_error_line(study_dir: Path, tmp_path: Path, capsys) -> None:
    import optuna

    from pmoloc.integrations.tune_results import main

    storage = f"sqlite:///{tmp_path / 'o.db'}"
    optuna.create_study(study_name="empty", storage=storage)
    failed = optuna.create_study(study_name="failed", storage=storage)
    failed.tell(failed.ask(), state=optuna.trial.TrialState.FAIL)
    cases = {
        ("nope", f"storage={storage}"): "no study 'nope'",
        ("empty", f"storage={storage}"): "has no trials",
        ("failed", f"storage={storage}"): "no finished trial",
        ("x", f"storage=sqlite:///{tmp_path / 'missing.db'}"): "does not exist",
    }
    for (name, st), message in cases.items():
        capsys.readouterr()
        assert main(["export", name, "actuator=A", st]) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("error: ") and message in err, err
    good = f"storage=sqlite:///{study_dir / 'optuna.db'}"
    assert main(["export", "pmoloc-A", "actuator=Z", good]) == 1
    assert "unknown actuator 'Z'" in capsys.readouterr().err
    assert main(["export", "pmoloc-A", good]) == 2  # no actuator: usage


def test_running_median_pruner_prunes_a_rising_running_mean() -> None:
    """The case optuna's MedianPruner misses: a running mean that starts low and rises."""
    import optuna

    from pmoloc.integrations.tune import make_pruner

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    options = {"n_startup_trials": 2, "n_warmup_steps": 1}
    ours = optuna.create_study(pruner=make_pruner(options))
    theirs = optuna.create_study(pruner=optuna.pruners.MedianPruner(**options))
    for study in (ours, theirs):
        for curve in ([0.4, 1.0, 1.5], [0.4, 1.2, 1.7]):
            t = study.ask()
            for step, v in enumerate(curve):
                t.report(v, step)
            study.tell(t, curve[-1])
    verdicts = []
    for study in (ours, theirs):
        t = study.ask()
        t.report(0.3, 0)  # easy first iteration, then worse than both at step 1
        t.report(2.5, 1)
        verdicts.append(t.should_prune())
    assert verdicts == [True, False]
    t = ours.ask()
    t.report(0.3, 0)
    t.report(0.9, 1)  # better than the median: goes on
    assert not t.should_prune()
    assert type(make_pruner({"enabled": False})).__name__ == "NopPruner"


def test_a_best_value_on_the_search_bound_is_warned() -> None:
    """A real optuna study whose optimum lies below the range: the best trial ends at the
    low end (log scale) and is named; a best inside the range, or a categorical, is not."""
    import optuna

    from pmoloc.integrations.tune_results import best_on_bound

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=0))
    study.enqueue_trial({"lambda_reg": 0.00106, "m": 60, "kind": "grid"})

    def objective(t: optuna.Trial) -> float:  # least at lambda_reg = 0.00106, the enqueued one
        t.suggest_int("m", 12, 1200), t.suggest_categorical("kind", ["grid", "random"])
        return (math.log(t.suggest_float("lambda_reg", 1e-3, 1.0, log=True) / 0.00106)) ** 2

    study.optimize(objective, n_trials=5)
    best = study.best_trial
    assert best.params["lambda_reg"] == 0.00106
    (warning,) = best_on_bound(best)
    assert warning == (
        "best lambda_reg = 0.00106 is at the low end of its search range [0.001, 1]: "
        "the optimum may lie below; widen the range"
    )
    inside = optuna.trial.create_trial(
        params={"lambda_reg": 0.01, "m": 1200},
        distributions={
            "lambda_reg": optuna.distributions.FloatDistribution(1e-3, 1.0, log=True),
            "m": optuna.distributions.IntDistribution(12, 1200),
        },
        value=1.0,
    )
    assert best_on_bound(inside) == [
        "best m = 1200 is at the high end of its search range [12, 1200]: the optimum may "
        "lie above; widen the range"
    ]


def test_the_command_line_refuses_unknown_settings_and_answers_help(capsys) -> None:
    from pmoloc.integrations.tune_results import main

    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: python -m pmoloc.tune") and "export" in out and "show" in out
    assert main(["export", "--help"]) == 0
    assert "actuator=<A|B|C>" in capsys.readouterr().out
    assert main([]) == 2
    assert main(["frob", "x"]) == 2
    assert "invalid choice: 'frob'" in capsys.readouterr().err
    assert main(["show", "x", "actuator=A"]) == 2  # show has no actuator
    assert "unknown setting 'actuator=A'" in capsys.readouterr().err
    assert main(["export", "x", "colour=red", "actuator=A"]) == 2
    assert "unknown setting 'colour=red'" in capsys.readouterr().err
    assert main(["export", "x"]) == 2
    assert "export needs actuator=<name>" in capsys.readouterr().err


def test_the_option_spelling_of_a_setting_is_the_same_setting(tmp_path: Path, capsys) -> None:
    from pmoloc.integrations.tune_results import main

    missing = f"sqlite:///{tmp_path / 'missing.db'}"
    for args in (
        ["export", "x", "actuator=A", f"storage={missing}"],
        ["export", f"--storage={missing}", "x", "--actuator=A"],
    ):
        assert main(args) == 1
        err = capsys.readouterr().err
        assert err == f"error: no study 'x': optuna storage {missing} does not exist\n", err
