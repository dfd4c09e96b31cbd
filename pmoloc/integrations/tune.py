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

The results -- the trials table, the ``tuning:`` block, the MLflow logging -- and the command
line are :mod:`pmoloc.integrations.tune_results`. This module does not import Hydra; optuna
and MLflow are imported when used.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pmoloc.errors import PmolocError, one_line
from pmoloc.tracking.tracker import PROJECT_ROOT, default_tracking_uri

PRUNED_TAG = "optuna.pruned"  #: on a pruned job's run: the trial step it was stopped at


class TuneError(PmolocError):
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
    n_startup_trials: int = 5,
    n_warmup_steps: int = 0,
    interval_steps: int = 1,
    n_min_trials: int = 1,
):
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
        raise TuneError(
            f"{storage} is not an Optuna storage{kind}: its tables are {shown}; "
            "give the study's own storage="
        )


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
        storage_of(tune, config.get("mlflow")),
        str(tune["study"]),
        int(tune["trial"]),
        tune.get("pruner"),
    )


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
