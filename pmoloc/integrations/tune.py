"""Optuna tuning of PMOLOC's σc, λ (and optionally M) over seeds.

    python run.py -m +tune=pmoloc hydra/sweeper=optuna actuator=B     # a study (conf/tune/)
    python run.py -m +tune=pmoloc hydra/sweeper=optuna actuator=B tune.trials=10  # 10 more
    python -m pmoloc.tune export pmoloc-B actuator=B [out=tuning.yaml] [storage=URL]
    python -m pmoloc.tune show pmoloc-B                                 # the trials
    table

How a sweep works (the sweeper is :mod:`hydra_plugins.pmoloc_optuna`, a subclass of Hydra's
Optuna sweeper plugin): every *trial* asks optuna's sampler (TPE, seeded) for parameters and
runs the experiment once per seed of ``tune.seeds`` (K seeds, one Hydra job and one nested
MLflow run each, one after the other); the trial's value is the mean over its seeds of
``mean_tracking_error`` (deg), so the tuner does not chase one seed's noise.

**Pruning.** Inside each job an iteration callback (:class:`TrialReporter`) reports to the
trial, through optuna's storage, after every control iteration: step ``t`` counts the trial's
iterations over its seeds in order (seed k, iteration i -> ``t = k * n + i``), the value is the
mean tracking error of the trial's iterations so far. Every trial runs the same seeds in the
same order, so step ``t`` means the same thing in every trial and a median pruner
(:func:`running_median_pruner`) compares like with like: a trial whose running mean is worse
than the median of the completed trials at the same step is stopped there (its run ends
FINISHED with the tag ``optuna.pruned`` = the step; the remaining seeds are skipped; the trial
is PRUNED).

**Storage.** ``tune.storage`` (null: ``optuna.db`` beside the MLflow SQLite file, else at the
project root); the same ``tune.study`` continues a study: its trials are kept and TPE learns
from them, ``tune.trials`` more are added.

**Results.** When the sweep ends, its MLflow parent run gets the best parameters (params
``best.<key>``), metrics ``best_value``, ``trials``, ``trials_complete``, ``trials_pruned``,
``trials_failed`` (the whole study), tags ``optuna.*``, and the artifacts ``optuna/trials.csv``,
``optuna/tuning.yaml`` (the export block), ``optuna/optimization_history.png`` and
``optuna/param_importances.png``.

This module does not import Hydra; optuna and MLflow are imported when used.
"""

from __future__ import annotations

import math
import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from pmoloc.tracking.tracker import PROJECT_ROOT, default_tracking_uri

#: search-space keys -> keys of an actuator's ``tuning`` block (conf/actuator/*.yaml)
TUNING_KEYS = {
    "controller.sigma_c": "sigma_c",
    "controller.error_gain": "error_gain",
    "controller.num_candidates": "num_candidates",
    "actuator.tuning.sigma_c": "sigma_c",
    "actuator.tuning.error_gain": "error_gain",
    "actuator.tuning.num_candidates": "num_candidates",
    "actuator.tuning.num_init_samples": "num_init_samples",
    "loop.num_init_samples": "num_init_samples",
}
PRUNED_TAG = "optuna.pruned"  #: on a pruned job's run: the trial step it was stopped at
TRIAL_TAG = "optuna.trial"  #: on every job's run: the trial number


class TuneError(Exception):
    """A study that cannot be used (unknown, empty, no finished trial): one line."""


# --------------------------------------------------------------------------- storage, study


def default_storage(tracking_uri: str | None = None) -> str:
    """Optuna's storage beside the MLflow SQLite file of ``tracking_uri`` (``sqlite:///…/
    optuna.db``); for a store that is not a SQLite file, ``optuna.db`` at the project root."""
    uri = tracking_uri or default_tracking_uri()
    if uri.startswith("sqlite:///"):
        path = Path(uri[len("sqlite:///") :])
        if str(path) not in ("", ":memory:"):
            return f"sqlite:///{path.resolve().parent / 'optuna.db'}"
    return f"sqlite:///{(PROJECT_ROOT / 'optuna.db').resolve()}"


def storage_of(tune: Mapping[str, Any], mlflow_cfg: Mapping[str, Any] | None) -> str:
    """The storage URL of a composed ``tune`` section (``storage`` or :func:`default_storage`)."""
    return tune.get("storage") or default_storage((mlflow_cfg or {}).get("tracking_uri"))


def tpe_sampler(
    seed: int | None = None,
    n_startup_trials: int = 10,
    n_ei_candidates: int = 24,
    multivariate: bool = False,
    **_deprecated: Any,
):
    """Optuna's TPE sampler from Hydra's ``TPESamplerConfig``, without the options optuna 4
    deprecated (``consider_prior``, ``prior_weight``, ...: their defaults; warned if given)."""
    import optuna

    return optuna.samplers.TPESampler(
        seed=seed,
        n_startup_trials=n_startup_trials,
        n_ei_candidates=n_ei_candidates,
        multivariate=multivariate,
    )


def make_pruner(options: Mapping[str, Any] | None):
    """The study's pruner from ``tune.pruner``: :class:`RunningMedianPruner` with its options
    (``n_startup_trials``, ``n_warmup_steps``, ``interval_steps``, ``n_min_trials``), or optuna's
    :class:`~optuna.pruners.NopPruner` if ``enabled: false``."""
    import optuna

    opts = dict(options or {})
    if not opts.pop("enabled", True):
        return optuna.pruners.NopPruner()
    return running_median_pruner(**opts)


def running_median_pruner(
    n_startup_trials: int = 5, n_warmup_steps: int = 0, interval_steps: int = 1,
    n_min_trials: int = 1,
):  # fmt: skip
    """A median pruner for a running mean: stop a trial whose value *at this step* is worse
    than the median of the completed trials' values at the same step.

    Optuna's :class:`~optuna.pruners.MedianPruner` compares the trial's *best* value over its
    steps so far, which suits a loss that falls as training goes on; a running mean of tracking
    errors rises and falls with the reference (the first iterations are easy), so its best is
    its first value and MedianPruner never prunes (measured: 0 of 30 trials on actuator A, two
    of them above the median at every step after the warm-up). The rule here is the same median
    stopping rule on the current value.
    """
    import numpy as np
    import optuna

    class RunningMedianPruner(optuna.pruners.BasePruner):
        def prune(self, study: Any, trial: Any) -> bool:
            step = trial.last_step
            if step is None or step < n_warmup_steps or (step - n_warmup_steps) % interval_steps:
                return False
            done = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
            if len(done) < max(n_startup_trials, 1):
                return False
            value = trial.intermediate_values[step]
            if not math.isfinite(value):
                return True
            others = [t.intermediate_values[step] for t in done if step in t.intermediate_values]
            if len(others) < n_min_trials:
                return False
            return bool(value > float(np.median(others)))

    return RunningMedianPruner()


#: tables every Optuna RDB storage has (its schema since optuna 1.x)
OPTUNA_TABLES = frozenset({"studies", "trials"})


def check_storage(storage: str) -> None:
    """Refuse a SQLite file that is not Optuna's, before Optuna opens it: Optuna adds its
    tables to any database it is given (an MLflow store, by ``storage=sqlite:///…/mlflow.db``)
    and a corrupt file is a SQLAlchemy traceback. A new or empty file passes (Optuna creates
    its schema), as does a storage that is not a SQLite file (Optuna reports it).

    Raises:
        TuneError: naming the storage: not a database, or a database of something else.
    """
    import sqlite3

    if not storage.startswith("sqlite:///"):
        return
    path = Path(storage[len("sqlite:///") :].split("?", 1)[0])
    if str(path) in ("", ":memory:"):
        raise TuneError(f"optuna storage {storage}: an in-memory database ends with its process")
    if not path.exists():
        return
    if not path.is_file():
        raise TuneError(f"optuna storage {storage}: {path} is not a regular file")
    try:  # read-only: looking must not change the file
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=20)
        try:
            rows = con.execute("SELECT name FROM sqlite_master WHERE type='table'").fetchall()
        finally:
            con.close()
    except sqlite3.Error as exc:
        raise TuneError(f"cannot open optuna storage {storage}: {exc}") from None
    tables = {r[0] for r in rows}
    if tables and not OPTUNA_TABLES <= tables:
        shown = ", ".join(sorted(tables)[:5]) + (", ..." if len(tables) > 5 else "")
        kind = " (an MLflow store)" if {"runs", "experiments"} <= tables else ""
        raise TuneError(f"{storage} is not an Optuna storage{kind}: its tables are {shown}; "
                        "give the study's own storage=")  # fmt: skip


def load_study(name: str, storage: str, pruner: Any = None):
    """The existing study ``name`` in ``storage``.

    Raises:
        TuneError: no such study (naming the ones there are).
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    check_storage(storage)
    try:
        known = [s.study_name for s in optuna.get_all_study_summaries(storage)]
    except Exception as exc:
        raise TuneError(f"cannot open optuna storage {storage}: {one_line(exc)}") from None
    if name not in known:
        there = ", ".join(sorted(known)) or "none"
        raise TuneError(f"no study {name!r} in {storage} (studies there: {there})")
    return optuna.load_study(study_name=name, storage=storage, pruner=pruner)


def one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"


def modern(dist: Any) -> Any:
    """Optuna 2's distribution classes (Hydra's plugin makes them) as ``Float``/``IntDistribution``
    (the same space; the old ones are deprecated and warn on every load from the storage)."""
    from optuna import distributions as D

    if isinstance(dist, (D.FloatDistribution, D.IntDistribution, D.CategoricalDistribution)):
        if type(dist) in (D.FloatDistribution, D.IntDistribution, D.CategoricalDistribution):
            return dist
    if isinstance(dist, D.CategoricalDistribution):
        return D.CategoricalDistribution(dist.choices)
    if isinstance(dist, D.FloatDistribution):
        return D.FloatDistribution(dist.low, dist.high, log=dist.log, step=dist.step)
    if isinstance(dist, D.IntDistribution):
        return D.IntDistribution(dist.low, dist.high, log=dist.log, step=dist.step)
    return dist


# --------------------------------------------------------------------------- inside a job


class TrialReporter:
    """An iteration callback that reports a trial's running mean tracking error to optuna and
    raises :class:`optuna.TrialPruned` when the study's pruner says so (see the module doc).

    Args:
        storage, study: where the trial is.
        trial_number: the trial (``tune.trial`` of the job).
        pruner: ``tune.pruner`` options (:func:`make_pruner`).
    """

    def __init__(self, storage: str, study: str, trial_number: int, pruner: Any) -> None:
        import optuna

        self.study = load_study(study, storage, pruner=make_pruner(pruner))
        storage_ = self.study._storage
        self.trial_id = storage_.get_trial_id_from_study_id_trial_number(
            self.study._study_id, int(trial_number)
        )
        self.trial = optuna.trial.Trial(self.study, self.trial_id)
        done = storage_.get_trial(self.trial_id).intermediate_values  # earlier seeds' steps
        self.step = (max(done) + 1) if done else 0
        self.total = done[max(done)] * self.step if done else 0.0  # their error sum
        self.pruned_at: int | None = None

    def __call__(self, r: Any) -> None:
        import optuna

        err = float(r.tracking_error)
        self.total += err if math.isfinite(err) else 0.0
        value = self.total / (self.step + 1)
        self.trial.report(value, self.step)
        step, self.step = self.step, self.step + 1
        if self.trial.should_prune():
            self.pruned_at = step
            raise optuna.TrialPruned(
                f"trial {self.trial.number} pruned at step {step} (running mean {value:.3f} deg)"
            )


def reporter_for(config: Mapping[str, Any]) -> TrialReporter | None:
    """The :class:`TrialReporter` of a resolved job config with ``tune.trial`` set, else None."""
    tune = config.get("tune")
    if not isinstance(tune, Mapping) or tune.get("trial") is None:
        return None
    return TrialReporter(
        storage_of(tune, config.get("mlflow")), str(tune["study"]), int(tune["trial"]),
        tune.get("pruner"),
    )  # fmt: skip


def mark_pruned(outcome: Any, reporter: TrialReporter) -> None:
    """A run stopped by the pruner did what the tuner asked: its MLflow run ends FINISHED with
    the tag :data:`PRUNED_TAG` (the runner ended it FAILED with ``TrialPruned``), and the
    outcome's status says FINISHED (the job returns its partial mean)."""
    from pmoloc.tracking.store import client as store_client

    client = store_client(outcome.tracking_uri)
    client.set_tag(outcome.run_id, PRUNED_TAG, str(reporter.pruned_at))
    try:
        client.delete_tag(outcome.run_id, "failure_reason")
    except Exception:  # no such tag
        pass
    client.set_terminated(outcome.run_id, "FINISHED")
    outcome.result.status, outcome.result.reason = "FINISHED", ""


class TrialTask:
    """The task function of a tuning job: ``run.py``'s, with a :class:`TrialReporter` among the
    run's iteration callbacks. Returns ``{"value", "pruned_at"}`` (``value`` None: failed).

    The callback goes in by wrapping ``run_experiment`` in the task function's module for the
    job's duration: ``run.py`` stays unaware of tuning (a tuning job is its one caller that
    adds a callback).
    """

    def __init__(self, task: Any) -> None:
        self.task = task

    def __call__(self, cfg: Any) -> dict[str, Any]:
        from omegaconf import OmegaConf

        tune = OmegaConf.to_container(cfg.tune, resolve=True) if "tune" in cfg else {}
        mlflow_cfg = OmegaConf.to_container(cfg.mlflow, resolve=True) if "mlflow" in cfg else {}
        reporter: TrialReporter | None = None
        if tune.get("trial") is not None:
            reporter = reporter_for({"tune": tune, "mlflow": mlflow_cfg})
        module = getattr(self.task, "__globals__", {})
        original = module.get("run_experiment")
        if reporter is None or original is None:
            return {"value": self.task(cfg), "pruned_at": None}

        def run_experiment(config, output_dir, callbacks=(), **kwargs):
            outcome = original(config, output_dir, callbacks=[*callbacks, reporter], **kwargs)
            if reporter.pruned_at is not None:
                mark_pruned(outcome, reporter)
            return outcome

        module["run_experiment"] = run_experiment
        try:
            value = self.task(cfg)
        finally:
            module["run_experiment"] = original
        return {"value": value, "pruned_at": reporter.pruned_at}


# --------------------------------------------------------------------------- results


def trials_table(study: Any):
    """The study's trials as a DataFrame (number, value, state, params, seeds, durations)."""
    attrs = ("number", "value", "state", "params", "user_attrs", "datetime_start",
             "datetime_complete", "duration")  # fmt: skip
    df = study.trials_dataframe(attrs=attrs)
    keep = ("user_attrs_seeds", "user_attrs_pruned_at_step")  # not the plugin's fixed overrides
    df = df[[c for c in df.columns if not c.startswith("user_attrs_") or c in keep]].copy()
    if "duration" in df:
        df["duration"] = df["duration"].dt.total_seconds()
    return df


def finished_trials(study: Any) -> list:
    import optuna

    return [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]


BOUND_MARGIN = 0.02  #: "on the bound": within this fraction of the searched range of it


def best_on_bound(trial: Any, margin: float = BOUND_MARGIN) -> list[str]:
    """One warning per parameter of ``trial`` (the best, say) that lies at an end of its
    search range -- within ``margin`` of the range's width, measured in log space for a
    log-scaled parameter: the optimum may lie beyond it, and the range should be widened.

    ``lambda_reg = 0.00106`` searched in ``[0.001, 1]`` (log) sits 0.8 % of the three
    decades from the low end: ``"best lambda_reg = 0.00106 is at the low end of its search
    range [0.001, 1]: the optimum may lie below; widen the range"``. Categorical parameters
    have no ends.
    """
    out = []
    for key, value in trial.params.items():
        dist = trial.distributions.get(key)
        low, high = getattr(dist, "low", None), getattr(dist, "high", None)
        if low is None or high is None or not high > low or isinstance(value, (str, bool)):
            continue
        if getattr(dist, "log", False) and low > 0:
            where = (math.log(value) - math.log(low)) / (math.log(high) - math.log(low))
        else:
            where = (value - low) / (high - low)
        for end, near, side in (("low", where <= margin, "below"),
                                ("high", where >= 1 - margin, "above")):  # fmt: skip
            if near:
                out.append(
                    f"best {key} = {value:.4g} is at the {end} end of its search range "
                    f"[{low:g}, {high:g}]: the optimum may lie {side}; widen the range"
                )
    return out


def tuning_block(study: Any, actuator: str, conf_dir: Path | None = None) -> str:
    """The best trial of ``study`` as a ``tuning:`` YAML block for ``conf/actuator/<actuator>.yaml``
    (keys not searched keep the actuator's current values).

    Raises:
        TuneError: an unknown actuator, an empty study, no finished trial.
    """
    conf_dir = conf_dir or PROJECT_ROOT / "conf"
    path = conf_dir / "actuator" / f"{actuator}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in (conf_dir / "actuator").glob("*.yaml"))
        raise TuneError(f"unknown actuator {actuator!r} (known: {', '.join(known)})")
    current = dict((yaml.safe_load(path.read_text()) or {}).get("tuning") or {})
    if not study.trials:
        raise TuneError(f"study {study.study_name!r} has no trials")
    done = finished_trials(study)
    if not done:
        raise TuneError(
            f"study {study.study_name!r} has no finished trial ({len(study.trials)} trials, "
            "none COMPLETE)"
        )
    best = min(done, key=lambda t: t.value)
    block = dict(current)
    for key, value in best.params.items():
        name = TUNING_KEYS.get(key)
        if name is None:
            continue
        block[name] = int(value) if name in ("num_candidates", "num_init_samples") else (
            float(f"{float(value):.4g}")
        )  # fmt: skip
    seeds = best.user_attrs.get("seeds")
    note = (
        f"# optuna study {study.study_name}, trial {best.number}: best of {len(done)} finished "
        f"of {len(study.trials)}, mean tracking error {best.value:.3f} deg"
        + (f" over seeds {', '.join(map(str, seeds))}" if seeds else "")
    )
    body = yaml.safe_dump({"tuning": block}, sort_keys=False, default_flow_style=False)
    head, rest = body.split("\n", 1)  # "tuning:", as in conf/actuator/*.yaml: note beside it
    return f"{head}            {note}\n{rest}"


def log_study(client: Any, run_id: str, study: Any, actuator: str | None, workdir: Path) -> None:
    """Log a study's results to the MLflow run ``run_id`` (see the module doc). Raises on a
    store error (the sweeper warns)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna
    from mlflow.entities import Metric, Param, RunTag

    states = [t.state for t in study.trials]
    count = {s: sum(1 for x in states if x == s) for s in optuna.trial.TrialState}
    now = int(__import__("time").time() * 1000)
    metrics = {
        "trials": len(states),
        "trials_complete": count[optuna.trial.TrialState.COMPLETE],
        "trials_pruned": count[optuna.trial.TrialState.PRUNED],
        "trials_failed": count[optuna.trial.TrialState.FAIL],
    }
    tags = {"optuna.study": study.study_name, "optuna.storage": str(study._storage_url)
            if hasattr(study, "_storage_url") else ""}  # fmt: skip
    params: dict[str, str] = {}
    done = finished_trials(study)
    if done:
        best = min(done, key=lambda t: t.value)
        metrics["best_value"] = best.value
        metrics["best_trial"] = best.number
        params = {f"best.{k}": str(v) for k, v in best.params.items()}
        tags["optuna.best_params"] = yaml.safe_dump(best.params, default_flow_style=True).strip()
        if bounds := best_on_bound(best):
            tags["optuna.best_on_bound"] = "; ".join(bounds)
            for line in bounds:
                print(f"warning: {line}", file=sys.stderr)
    client.log_batch(
        run_id,
        metrics=[Metric(k, float(v), now, 0) for k, v in metrics.items()],
        params=[Param(k, v) for k, v in params.items()],
        tags=[RunTag(k, v[:5000]) for k, v in tags.items() if v],
    )
    out = workdir / "optuna"
    out.mkdir(parents=True, exist_ok=True)
    trials_table(study).to_csv(out / "trials.csv", index=False)
    if done and actuator:
        try:
            (out / "tuning.yaml").write_text(tuning_block(study, actuator))
        except TuneError as exc:
            (out / "tuning.yaml").write_text(f"# {exc}\n")
    from optuna.visualization import matplotlib as vm

    plots = {"optimization_history.png": vm.plot_optimization_history,
             "param_importances.png": vm.plot_param_importances}  # fmt: skip
    for name, plot in plots.items():
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                ax = plot(study)
            for w in caught:  # "too few trials to compute importances", ...: one line each
                if not issubclass(w.category, optuna.exceptions.ExperimentalWarning):
                    print(f"warning: optuna plot {name}: {w.message}", file=sys.stderr)
            fig = ax.figure if hasattr(ax, "figure") else ax.flat[0].figure
            fig.set_size_inches(7, 4.5)
            fig.savefig(out / name, dpi=110, bbox_inches="tight")  # the legend is outside
            plt.close(fig)
        except Exception as exc:  # e.g. importances need 2 finished trials
            print(f"warning: optuna plot {name} skipped: {one_line(exc)}", file=sys.stderr)
    client.log_artifacts(run_id, str(out), artifact_path="optuna")


# --------------------------------------------------------------------------- command line


def _parse(argv: Sequence[str]) -> tuple[list[str], dict[str, str]]:
    pos, kv = [], {}
    for a in argv:
        if "=" in a and not a.startswith("-"):
            k, _, v = a.partition("=")
            kv[k] = v
        elif a.startswith("--") and "=" in a:
            k, _, v = a[2:].partition("=")
            kv[k] = v
        else:
            pos.append(a)
    return pos, kv


USAGE = (
    "usage: python -m pmoloc.tune export <study> actuator=<A|B|C> [out=FILE] [storage=URL] "
    "[mlflow.tracking_uri=URI]\n       python -m pmoloc.tune show <study> [storage=URL]"
)


def main(argv: Sequence[str] | None = None) -> int:
    """``export`` prints (and with ``out=`` writes) the best trial's ``tuning:`` block;
    ``show`` prints the trials table. Exit 0; 2 for bad usage; 1 for an unusable study."""
    pos, kv = _parse(list(sys.argv[1:] if argv is None else argv))
    if len(pos) != 2 or pos[0] not in ("export", "show"):
        print(USAGE, file=sys.stderr)
        return 2
    command, name = pos
    unknown = set(kv) - {"actuator", "out", "storage", "mlflow.tracking_uri"}
    if unknown:
        print(f"error: unknown option {sorted(unknown)[0]!r}\n{USAGE}", file=sys.stderr)
        return 2
    storage = kv.get("storage") or default_storage(kv.get("mlflow.tracking_uri"))
    try:
        if command == "export" and "actuator" not in kv:
            print(f"error: export needs actuator=<name>\n{USAGE}", file=sys.stderr)
            return 2
        if storage.startswith("sqlite:///") and not Path(storage[10:]).is_file():
            raise TuneError(f"no study {name!r}: optuna storage {storage} does not exist")
        study = load_study(name, storage)
        if command == "show":
            print(trials_table(study).to_string(index=False))
            return 0
        block = tuning_block(study, kv["actuator"])
        if done := finished_trials(study):
            for line in best_on_bound(min(done, key=lambda t: t.value)):
                print(f"warning: {line}", file=sys.stderr)
        if kv.get("out"):
            try:
                Path(kv["out"]).write_text(block)
            except OSError as exc:
                raise TuneError(f"cannot write {kv['out']}: {exc.strerror or exc}") from None
        print(block, end="")
        return 0
    except TuneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
