"""MLflow's side of a run that the tracker needs: MLflow itself, imported on first use, the
run tags MLflow defines, and the experiment a run goes to (created and tagged for the UI if
new). The conventions are in docs/conventions.md.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from pmoloc.tracking.store import sqlite_path


class LazyImport:
    """A module, or one of its attributes, imported on first use.

    Importing :mod:`pmoloc.tracking` does not import MLflow (1-2 s, most of a smoke run's
    start-up): the first MLflow call does.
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


mlflow = LazyImport("mlflow")
Metric, Param, RunStatus = (
    LazyImport("mlflow.entities", n) for n in ("Metric", "Param", "RunStatus")
)
MLFLOW_RUN_NAME = "mlflow.runName"  # mlflow.utils.mlflow_tags' values, without importing MLflow
MLFLOW_PARENT_RUN_ID = "mlflow.parentRunId"


def run_status(status: str) -> str:
    """``status`` (``FINISHED``, ``FAILED``, ``KILLED``, ...) as MLflow spells it."""
    return RunStatus.to_string(RunStatus.from_string(status))


#: the experiment tag that makes the MLflow UI open an experiment as model development (its
#: runs table, metrics and artifacts) instead of the GenAI view ("Send your first trace")
EXPERIMENT_KIND = ("mlflow.experimentKind", "custom_model_development")


def retire_empty_default(client: mlflow.MlflowClient) -> bool:
    """Move MLflow's "Default" experiment to the trash if it holds no run.

    A SQL store creates it with its schema; runs here go to named experiments, so it would
    sit empty at the top of the UI's list. Deleted, it is out of sight but kept (the store
    does not create it again; ``mlflow experiments restore --experiment-id 0`` brings it back).
    Returns whether it was deleted; a store that refuses is left as it is.
    """
    try:
        default = client.get_experiment_by_name("Default")
        if default is None or default.lifecycle_stage != "active":
            return False
        if client.search_runs([default.experiment_id], max_results=1, run_view_type=3):
            return False
        client.delete_experiment(default.experiment_id)
        return True
    except mlflow.exceptions.MlflowException:
        return False


def get_or_create_experiment(client: mlflow.MlflowClient, name: str, tracking_uri: str) -> str:
    """The id of experiment ``name``; created (artifacts beside a local SQLite store) if new,
    and tagged as a model-development experiment (:data:`EXPERIMENT_KIND`)."""
    exp = client.get_experiment_by_name(name)
    if exp is None:
        location = None
        db = sqlite_path(tracking_uri)
        if db is not None:
            location = (db.parent / "mlartifacts").resolve().as_uri()
        error = None
        try:
            client.create_experiment(name, artifact_location=location)
        except mlflow.exceptions.MlflowException as exc:  # created concurrently by a parallel job?
            error = exc
        exp = client.get_experiment_by_name(name)
        if exp is None:  # no: the store refused (read-only, ...)
            raise error or mlflow.exceptions.MlflowException(
                f"could not create experiment {name!r}"
            )
        retire_empty_default(client)
    if exp.tags.get(EXPERIMENT_KIND[0]) != EXPERIMENT_KIND[1]:
        client.set_experiment_tag(exp.experiment_id, *EXPERIMENT_KIND)
    return exp.experiment_id
