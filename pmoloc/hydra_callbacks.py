"""Hydra callbacks: one MLflow parent run per multirun sweep, the jobs nested under it.

Registered in ``conf/config.yaml`` (``hydra.callbacks.mlflow_sweep``). In a multirun the
callback, in the launching process and before any job starts, creates the experiment and a
parent run and writes its id to ``<sweep dir>/mlflow_parent_run_id``; each job (a local
process, a joblib worker or a SLURM task) reads it and nests its run there
(:func:`parent_run_id`). When the sweep ends, the jobs' runs are read back from the MLflow
store and aggregated over seeds onto the parent (:mod:`pmoloc.aggregate`: ``aggregate.csv``,
``aggregate.md``, ``aggregate.png``, ``aggregate_pairs.csv``; on an error a warning and the
tag ``aggregate_error`` instead, the sweep goes on), then the parent run is closed, FAILED if a
job failed. This module is the only one of ``pmoloc`` that imports Hydra.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

PARENT_FILE = "mlflow_parent_run_id"
SWEPT_FILE = "swept_keys"  #: the keys a multirun varies, one per line (for child run names)
log = logging.getLogger(__name__)


class MlflowSweepCallback(Callback):
    """Create and close the parent MLflow run of a multirun sweep."""

    def __init__(self) -> None:
        self.parent: tuple[str, str] | None = None  # (tracking URI, run id): picklable
        self.failed = 0

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        from pmoloc.provenance import export_command
        from pmoloc.tracking import RunTracker

        export_command()  # jobs in worker processes (joblib) tag the sweep's command line
        sweep_dir = Path(config.hydra.sweep.dir)
        ml = OmegaConf.to_container(config.mlflow, resolve=True)
        overrides = " ".join(config.hydra.overrides.task)
        tracker = RunTracker(
            sweep_dir, experiment=ml.get("experiment") or "runs",
            run_name=f"sweep {overrides}".strip(), tracking_uri=ml.get("tracking_uri"),
            tags={"sweep": "true", "overrides": overrides},
        )  # fmt: skip
        (sweep_dir / PARENT_FILE).write_text(tracker.run_id)
        (sweep_dir / SWEPT_FILE).write_text("\n".join(swept_keys(config)))
        self.parent = (tracker.tracking_uri, tracker.run_id)

    def on_job_end(self, config: DictConfig, job_return: Any, **kwargs: Any) -> None:
        status = getattr(job_return, "status", None)
        if status is not None and status.name == "FAILED":
            self.failed += 1

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        import mlflow

        if self.parent is not None:
            uri, run_id = self.parent
            aggregate_sweep(uri, run_id)
            mlflow.MlflowClient(uri).set_terminated(run_id, "FAILED" if self.failed else "FINISHED")


def aggregate_sweep(tracking_uri: str, run_id: str) -> None:
    """Aggregate the children of parent run ``run_id`` onto it; never raises.

    On an error: one warning line and the tag ``aggregate_error`` on the parent.
    """
    import mlflow

    from pmoloc.tracking import RetryingClient

    client = RetryingClient(mlflow.MlflowClient(tracking_uri))
    try:
        from pmoloc.aggregate import aggregate, collect, log_to_run

        log_to_run(client, run_id, aggregate(collect(client, parent_run_id=run_id)))
    except Exception as exc:
        lines = str(exc).strip().splitlines()
        message = f"{type(exc).__name__}: {lines[0] if lines else ''}"
        log.warning("aggregate of sweep run %s failed: %s", run_id, message)
        try:
            client.set_tag(run_id, "aggregate_error", message[:5000])
        except Exception:  # the store itself is gone: the warning has said it
            pass


def swept_keys(config: DictConfig) -> list[str]:
    """The keys a multirun varies: its command-line overrides with a choice (``a=1,2``,
    ``range(...)``, ``choice(...)``) and the sweeper's ``params`` (a ``sweep=`` config's)."""
    keys = []
    for override in config.hydra.overrides.task:
        key, _, value = override.lstrip("~+").partition("=")
        if "," in value or value.startswith(("range(", "choice(", "interval(", "glob(")):
            keys.append(key)
    params = OmegaConf.select(config, "hydra.sweeper.params") or {}
    return keys + [k for k in params if k not in keys]


def child_run_name(override_dirname: str, swept: list[str]) -> str:
    """A sweep child's run name: the swept keys first (in sweep order), then the rest.

    ``"actuator=B,controller=ilmpc,seed=2,smoke=True"`` with ``swept = ["controller", "seed"]``
    -> ``"controller=ilmpc, seed=2 | actuator=B, smoke=True"``: the MLflow runs table cuts
    long names, so what tells the children apart comes first.
    """
    items = [i for i in override_dirname.split(",") if i]
    merged: list[str] = []
    for item in items:  # a value with a comma ("values=[50,70]") continues the item before
        if merged and "=" not in item:
            merged[-1] += "," + item
        else:
            merged.append(item)
    rank = {k: n for n, k in enumerate(swept)}
    key = lambda item: item.lstrip("~+").split("=", 1)[0]  # noqa: E731
    first = sorted((i for i in merged if key(i) in rank), key=lambda i: rank[key(i)])
    rest = [i for i in merged if key(i) not in rank]
    return ", ".join(first) + (" | " + ", ".join(rest) if rest and first else ", ".join(rest))


def sweep_child_name() -> str | None:
    """The run name of the current multirun job (:func:`child_run_name`), else ``None``."""
    try:
        hc = HydraConfig.get()
    except ValueError:
        return None
    if hc.mode != RunMode.MULTIRUN:
        return None
    path = Path(hc.sweep.dir) / SWEPT_FILE
    swept = path.read_text().split() if path.exists() else []
    return child_run_name(hc.job.override_dirname, swept)


def parent_run_id() -> str | None:
    """The sweep's parent run id inside a multirun job, else ``None``."""
    try:
        hc = HydraConfig.get()
    except ValueError:  # not under Hydra
        return None
    if hc.mode != RunMode.MULTIRUN:
        return None
    path = Path(hc.sweep.dir) / PARENT_FILE
    return path.read_text().strip() if path.exists() else None
