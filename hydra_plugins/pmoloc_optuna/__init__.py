"""Hydra's Optuna sweeper with seeds, pruning and MLflow results (:mod:`pmoloc.integrations.tune`,
:mod:`pmoloc.integrations.tune_results`).

``conf/tune/pmoloc.yaml`` puts this class behind ``hydra/sweeper=optuna``
(``hydra.sweeper._target_``); the plugin's own config (sampler, direction, storage,
study_name, n_trials, params) is unchanged, the options it lacks are in ``tune``:
``tune.seeds`` (every trial runs them all, one job each, one after the other; the value is the
mean of their mean tracking errors) and ``tune.pruner`` (optuna's median pruner, fed per control
iteration by :class:`pmoloc.integrations.tune.TrialReporter` inside each job).
``hydra.sweeper.n_jobs`` and
``max_failure_rate`` are not used: trials run one after another (a failed job fails its trial
and the sweep goes on, as every sweep of this project does).

Imported by Hydra's plugin scan on every start of ``run.py``: optuna loads only in a sweep.
"""

from __future__ import annotations

import logging
import math
import warnings
from pathlib import Path
from typing import Any

from hydra.types import HydraContext, TaskFunction
from hydra_plugins.hydra_optuna_sweeper.optuna_sweeper import OptunaSweeper
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)


class PmolocOptunaSweeper(OptunaSweeper):
    """:class:`OptunaSweeper` whose trials are K seeded jobs each, pruned per iteration."""

    def setup(
        self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig
    ) -> None:
        from pmoloc.integrations.tune import TrialTask

        tune = OmegaConf.to_container(config.tune, resolve=True) if "tune" in config else {}
        self.tune: dict[str, Any] = tune or {}
        self.task_config = config
        super().setup(
            hydra_context=hydra_context, task_function=TrialTask(task_function), config=config
        )

    def sweep(self, arguments: list[str]) -> None:
        import optuna
        from hydra_plugins.hydra_optuna_sweeper._impl import create_params_from_overrides

        from pmoloc.integrations import tune as T

        impl, config = self.sweeper, self.task_config
        seeds = [int(s) for s in self.tune.get("seeds") or [0]]
        mlflow_cfg = OmegaConf.to_container(config.mlflow, resolve=True)
        storage = impl.storage or T.storage_of(self.tune, mlflow_cfg)
        name = impl.study_name or self.tune.get("study") or "pmoloc"
        if any(a.split("=", 1)[0].lstrip("+~") == "seed" for a in arguments):
            raise SystemExit("tuning: seed= is set by tune.seeds (the seeds of every trial)")
        impl._process_searchspace_config()
        params_conf = impl._parse_sweeper_params_config() + list(arguments)
        with warnings.catch_warnings():  # the plugin builds optuna 2's distribution classes
            warnings.simplefilter("ignore", FutureWarning)
            space, fixed = create_params_from_overrides(params_conf)
        space = {k: T.modern(d) for k, d in space.items() if k not in fixed}
        if storage.startswith("sqlite:///"):
            Path(storage[len("sqlite:///") :]).parent.mkdir(parents=True, exist_ok=True)
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        try:
            T.check_storage(storage)
            study = optuna.create_study(
                study_name=name,
                storage=storage,
                sampler=impl.sampler,
                pruner=T.make_pruner(self.tune.get("pruner")),
                directions=impl._get_directions(),
                load_if_exists=True,
            )
        except Exception as exc:  # a corrupt or foreign file: one line, the parent says why
            from pmoloc.errors import one_line
            from pmoloc.integrations.hydra_callbacks import end_open_sweeps

            why = one_line(exc)
            message = f"tuning not started: optuna storage {storage}: {why}"
            end_open_sweeps("FAILED", message)
            raise SystemExit(message) from None
        before = len(study.trials)
        if before == 0:  # a new study: first the given points (e.g. the hand-set values)
            for point in self.tune.get("enqueue") or []:
                study.enqueue_trial({k: v for k, v in dict(point).items() if k in space})
        log.info(
            "optuna study %s in %s: %d trials so far, %d to add, seeds %s",
            name,
            storage,
            before,
            impl.n_trials,
            seeds,
        )
        for _ in range(impl.n_trials):
            trial = study.ask()
            overrides = impl._configure_trials([trial], space, fixed)[0]
            trial.set_user_attr("seeds", seeds)
            values: list[float] = []
            state, pruned_at = optuna.trial.TrialState.COMPLETE, None
            for seed in seeds:
                job = (*overrides, f"tune.trial={trial.number}", f"seed={seed}")
                try:
                    ret = impl.launcher.launch([job], initial_job_idx=impl.job_idx)[0]
                except BaseException:  # Ctrl-C, a launcher error: the trial is not left RUNNING
                    study.tell(trial, state=optuna.trial.TrialState.FAIL)
                    raise
                impl.job_idx += 1
                try:
                    out = ret.return_value  # re-raises the job's exception
                except Exception as exc:
                    log.warning("trial %d seed %d failed: %s", trial.number, seed, exc)
                    out = None
                value = out.get("value") if isinstance(out, dict) else None
                if value is None or not math.isfinite(float(value)):
                    state = optuna.trial.TrialState.FAIL
                    break
                values.append(float(value))
                if out.get("pruned_at") is not None:
                    state, pruned_at = optuna.trial.TrialState.PRUNED, out["pruned_at"]
                    break
            if state == optuna.trial.TrialState.COMPLETE:
                study.tell(trial, sum(values) / len(values))
                log.info(
                    "trial %d: %s -> %.4f deg",
                    trial.number,
                    dict(trial.params),
                    sum(values) / len(values),
                )
            else:
                trial.set_user_attr("pruned_at_step", pruned_at)
                study.tell(trial, state=state)
                log.info("trial %d: %s %s", trial.number, dict(trial.params), state.name)
        self._report(study, before)

    def _report(self, study: Any, before: int) -> None:
        """The best trial to the console, the sweep directory and the MLflow parent run."""
        from pmoloc.errors import one_line
        from pmoloc.integrations import tune_results as R

        sweep_dir = Path(self.task_config.hydra.sweep.dir)
        done = R.finished_trials(study)
        best = min(done, key=lambda t: t.value) if done else None
        summary = {
            "name": "optuna",
            "study": study.study_name,
            "trials": len(study.trials),
            "trials_added": len(study.trials) - before,
            "best_params": dict(best.params) if best else None,
            "best_value": best.value if best else None,
            "best_trial": best.number if best else None,
        }
        sweep_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(OmegaConf.create(summary), sweep_dir / "optimization_results.yaml")
        print(
            f"optuna study {study.study_name}: {len(study.trials)} trials "
            f"({summary['trials_added']} added); best "
            + (
                f"trial {best.number}: {dict(best.params)} -> {best.value:.3f} deg"
                if best
                else "none (no finished trial)"
            ),
            flush=True,
        )
        parent = sweep_dir / "mlflow_parent_run_id"
        uri = sweep_dir / "mlflow_tracking_uri"
        if not (parent.exists() and uri.exists()):
            log.warning("no MLflow parent run for this sweep: optuna results not logged")
            return
        try:
            import mlflow

            from pmoloc.tracking.tracker import RetryingClient

            client = RetryingClient(mlflow.MlflowClient(uri.read_text().strip()))
            actuator = OmegaConf.select(self.task_config, "actuator.name")
            R.log_study(client, parent.read_text().strip(), study, actuator, sweep_dir)
        except Exception as exc:
            log.warning("logging the optuna results to MLflow failed: %s", one_line(exc))
