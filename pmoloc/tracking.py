"""Experiment tracking: MLflow runs plus plain files in the run's output directory (DESIGN §10).

One :class:`RunTracker` per run. It writes, as the run goes:

* MLflow (explicit tracking URI; the embedded default is ``sqlite:///<project>/mlflow.db``):
  params flattened from the resolved config, the config as ``config.yaml``, per-iteration
  metrics (``tracking_error``, ``relative_error`` at ``step=i``), the per-run metrics of
  DESIGN §8, ``summary.json``, ``timeseries.csv`` and the tracking figure (``log_figure``);
* the same files in the output directory (Hydra's run dir for ``run.py``).

It talks to MLflow through an :class:`mlflow.MlflowClient` (no global "active run"), so a
parent run with nested child runs is just a ``parent_run_id`` tag.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping
from importlib import import_module
from pathlib import Path
from typing import Any

from pmoloc.loop import IterationResult, RunResult
from pmoloc.provenance import PROJECT_ROOT, run_tags


class _Lazy:
    """A module, or one of its attributes, imported on first use.

    ``import pmoloc.tracking`` does not import MLflow (1-2 s, most of a smoke run's start-up):
    the first MLflow call does.
    """

    def __init__(self, module: str, attr: str | None = None) -> None:
        self._module, self._attr = module, attr

    def _get(self) -> Any:
        obj = import_module(self._module)
        return obj if self._attr is None else getattr(obj, self._attr)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):  # no proxying of dunder lookups (copying, pickling, repr)
            raise AttributeError(name)
        return getattr(self._get(), name)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self._get()(*args, **kwargs)


mlflow = _Lazy("mlflow")
Metric, Param, RunStatus = (_Lazy("mlflow.entities", n) for n in ("Metric", "Param", "RunStatus"))
MLFLOW_RUN_NAME = "mlflow.runName"  # mlflow.utils.mlflow_tags' values, without importing MLflow
MLFLOW_PARENT_RUN_ID = "mlflow.parentRunId"


def default_tracking_uri(root: Path = PROJECT_ROOT) -> str:
    """``$MLFLOW_TRACKING_URI`` if set, else the embedded SQLite store at the project root."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{(root / 'mlflow.db').resolve()}"


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": "1"}``; lists become their string form."""
    out: dict[str, str] = {}
    for key, value in d.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = str(value)
    return out


class RetryingClient:
    """An ``MlflowClient`` whose calls retry while the SQLite store is locked.

    Parallel jobs (joblib, SLURM) share one SQLite file; SQLite allows one writer at a time
    and a busy writer makes the others fail with "database is locked". Each call is retried
    with exponential backoff (up to ~60 s in all) so that no run or metric is lost.
    """

    def __init__(self, client: mlflow.MlflowClient, attempts: int = 12) -> None:
        self._client, self._attempts = client, attempts

    def __getattr__(self, name: str):
        if name.startswith("_"):  # no proxying of private/dunder lookups (pickling, copying)
            raise AttributeError(name)
        fn = getattr(self._client, name)
        if not callable(fn):
            return fn

        def call(*args, **kwargs):
            delay = 0.05
            for attempt in range(self._attempts):
                try:
                    return fn(*args, **kwargs)
                except Exception as exc:  # MlflowException wrapping sqlite3.OperationalError
                    if "locked" not in str(exc).lower() or attempt == self._attempts - 1:
                        raise
                    time.sleep(delay)
                    delay = min(2 * delay, 10.0)

        return call


class RunTracker:
    """Log one run to MLflow and to ``output_dir``.

    Args:
        output_dir: where ``summary.json``, ``timeseries.csv`` and figures are written.
        experiment: MLflow experiment name (created if missing).
        run_name: MLflow run name.
        tracking_uri: MLflow tracking URI; default :func:`default_tracking_uri`.
        parent_run_id: make this run a nested child of that run.
        tags: extra MLflow tags, on top of the code identity of :func:`pmoloc.provenance.run_tags`
            (git commit, dirty flag, command line, user, package version).
    """

    def __init__(
        self,
        output_dir: str | Path,
        experiment: str,
        run_name: str,
        tracking_uri: str | None = None,
        parent_run_id: str | None = None,
        tags: Mapping[str, str] | None = None,
    ) -> None:
        self.output_dir = Path(output_dir)
        self.output_dir.mkdir(parents=True, exist_ok=True)
        self.tracking_uri = tracking_uri or default_tracking_uri()
        self.client = RetryingClient(mlflow.MlflowClient(tracking_uri=self.tracking_uri))
        self.experiment_id = get_or_create_experiment(self.client, experiment, self.tracking_uri)
        all_tags = {**run_tags(), MLFLOW_RUN_NAME: run_name, **(tags or {})}
        if parent_run_id:
            all_tags[MLFLOW_PARENT_RUN_ID] = parent_run_id
        self.run_id = self.client.create_run(self.experiment_id, tags=all_tags).info.run_id
        self.ended = False

    # ---------------------------------------------------------------- during the run
    def log_config(self, config: Mapping[str, Any], config_yaml: str) -> None:
        """Flattened params (in batches of 100, MLflow's limit) and ``config.yaml``.

        Only the values a run uses become params: ``actuator.tuning`` (the actuator's defaults,
        interpolated into ``controller.*``, where they are logged) is left out.
        """
        used = {**config, "actuator": {k: v for k, v in dict(config.get("actuator") or {}).items()
                                       if k != "tuning"}}  # fmt: skip
        params = [Param(k, v[:6000]) for k, v in flatten(used).items()]
        for i in range(0, len(params), 100):
            self.client.log_batch(self.run_id, params=params[i : i + 100])
        (self.output_dir / "config.yaml").write_text(config_yaml)
        self.client.log_text(self.run_id, config_yaml, "config.yaml")

    def log_metrics(self, metrics: Mapping[str, float], step: int = 0) -> None:
        """Log ``metrics`` at ``step``, rounded to :data:`METRIC_DIGITS` significant digits
        (the UI shows stored values as they are; ``summary.json`` keeps full precision).
        ``None`` (undefined) is not logged."""
        now = int(time.time() * 1000)
        batch = [Metric(k, _significant(float(v)), now, step) for k, v in metrics.items()
                 if v is not None]  # fmt: skip
        if batch:
            self.client.log_batch(self.run_id, metrics=batch)

    def log_iteration(self, res: IterationResult) -> None:
        """Per-iteration metrics at ``step = i``: the names of DESIGN §8, timings and the
        model's one-step scores (``model_nlpd``, ``model_rmse_deg``, ``model_coverage95``, ...,
        :mod:`pmoloc.diagnostics`; not logged when the controller has no model)."""
        self.log_metrics(
            {
                "tracking_error": res.tracking_error,
                "relative_error": res.relative_error,
                "iteration_model_time_s": res.model_time_s,
                "iteration_policy_time_s": res.policy_time_s,
                "iteration_rise_time_s": res.step.rise_time_s,
                "iteration_settling_time_s": res.step.settling_time_s,
                "iteration_overshoot_pct": res.step.overshoot_pct,
                "num_data": res.num_data,
                **res.model_metrics,  # None (no model) is skipped
            },
            step=res.index,
        )

    def log_figure(self, figure, name: str) -> None:
        """Save ``figure`` as ``name`` in ``output_dir`` and log it to MLflow."""
        figure.savefig(self.output_dir / name, dpi=120)
        self.client.log_figure(self.run_id, figure, name)

    def log_file(self, path: Path) -> None:
        self.client.log_artifact(self.run_id, str(path))

    # ---------------------------------------------------------------- at the end
    def finish(self, result: RunResult, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Write ``summary.json`` and ``timeseries.csv``, log per-run metrics, end the run."""
        summary = summary_dict(result, extra)
        self.log_metrics(result.metrics.to_dict())
        self.write_files(result, summary)
        self.end(result.status, result.reason)
        return summary

    def write_files(self, result: RunResult, summary: Mapping[str, Any]) -> None:
        summary_path = self.output_dir / "summary.json"
        summary_path.write_text(strict_json(summary))
        series_path = self.output_dir / "timeseries.csv"
        if result.timeseries.path is None or Path(result.timeseries.path) != series_path:
            result.timeseries.write_csv(series_path)  # not streamed there during the run
        for path in (summary_path, series_path):
            self.log_file(path)

    def end(self, status: str = "FINISHED", reason: str = "") -> None:
        """End the MLflow run with ``status`` (FINISHED, FAILED, KILLED). Idempotent."""
        if self.ended:
            return
        if reason:
            self.client.set_tag(self.run_id, "failure_reason", reason[:5000])
        self.client.set_terminated(
            self.run_id, status=RunStatus.to_string(RunStatus.from_string(status))
        )
        self.ended = True


METRIC_DIGITS = 6  #: significant digits of MLflow metric values


def _significant(v: float, digits: int = METRIC_DIGITS) -> float:
    return float(f"{v:.{digits}g}") if math.isfinite(v) else v


def strict_json(data: Any) -> str:
    """``data`` as strict JSON (RFC 8259): NaN and ±inf, undefined values, become ``null``."""

    def clean(v: Any) -> Any:
        if isinstance(v, Mapping):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        if isinstance(v, float | int) and not isinstance(v, bool):
            return v if math.isfinite(v) else None
        return v

    return json.dumps(clean(data), indent=2, allow_nan=False, default=float)


def summary_dict(result: RunResult, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The content of ``summary.json``: status, per-run metrics and per-iteration rows."""
    return {
        "status": result.status,
        "reason": result.reason,
        **result.metrics.to_dict(),
        "iterations": [iteration_row(r) for r in result.iterations],
        **(extra or {}),
    }


def iteration_row(r: IterationResult) -> dict[str, float | None]:
    """One per-iteration row of ``summary.json`` (the model's scores ``null`` without one)."""
    return {
        "iteration": r.index,
        "reference": r.reference_peak,
        "tracking_error": r.tracking_error,
        "relative_error": r.relative_error,
        "rise_time_s": r.step.rise_time_s,
        "settling_time_s": r.step.settling_time_s,
        "overshoot_pct": r.step.overshoot_pct,
        "model_time_s": r.model_time_s,
        "policy_time_s": r.policy_time_s,
        "num_data": r.num_data,
        **r.model_metrics,
    }


#: the experiment tag that makes the MLflow UI open an experiment as model development (its
#: runs table, metrics and artifacts) instead of the GenAI view ("Send your first trace")
EXPERIMENT_KIND = ("mlflow.experimentKind", "custom_model_development")


def get_or_create_experiment(client: mlflow.MlflowClient, name: str, tracking_uri: str) -> str:
    """The id of experiment ``name``; created (artifacts beside a local SQLite store) if new,
    and tagged as a model-development experiment (:data:`EXPERIMENT_KIND`)."""
    exp = client.get_experiment_by_name(name)
    if exp is None:
        location = None
        if tracking_uri.startswith("sqlite:///"):
            db = Path(tracking_uri[len("sqlite:///") :])
            location = (db.parent / "mlartifacts").resolve().as_uri()
        try:
            client.create_experiment(name, artifact_location=location)
        except mlflow.exceptions.MlflowException:  # created concurrently by a parallel job
            pass
        exp = client.get_experiment_by_name(name)
        if exp is None:
            raise mlflow.exceptions.MlflowException(f"could not create experiment {name!r}")
    if exp.tags.get(EXPERIMENT_KIND[0]) != EXPERIMENT_KIND[1]:
        client.set_experiment_tag(exp.experiment_id, *EXPERIMENT_KIND)
    return exp.experiment_id
