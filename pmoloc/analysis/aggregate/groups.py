"""Which runs belong together: the runs of a sweep or an experiment from MLflow (:func:`collect`)
and each run's group and seed (:func:`record_of`).

A run's group is its non-seed overrides: the ``pmoloc.overrides`` tag that ``run.py`` sets,
without ``seed=``, ``mlflow.*`` and ``hydra.*`` (else the ``label`` tag of figure runs, else
the run name minus its seed part); its seed is the ``seed`` param. Its metrics are the run-level
ones (not :data:`PER_ITERATION` nor ``iteration_*``, the ones logged at ``step = i``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from pmoloc.analysis import diagnostics

OVERRIDES_TAG = "pmoloc.overrides"
JOB_TAG = "pmoloc.job"  #: a sweep child's Hydra job number
#: metrics logged per iteration (their latest value is no run-level number)
PER_ITERATION = ("tracking_error", "relative_error", "num_data", *diagnostics.METRICS)


class AggregateError(Exception):
    """Nothing to aggregate: an unknown run or experiment, or no runs."""


@dataclass
class RunRecord:
    """What aggregation needs of one run."""

    run_id: str
    group: str
    seed: int | None
    status: str
    metrics: dict[str, float]
    start_time: int = 0
    job: int | None = None  #: a sweep child's Hydra job number (the sweep's order)


def is_run_level(name: str) -> bool:
    """Whether metric ``name`` is a per-run metric (not a per-iteration one)."""
    return name not in PER_ITERATION and not name.startswith("iteration_")


def _int(text: Any, default: int | None = None) -> int | None:
    try:
        return int(float(text))
    except (TypeError, ValueError):
        return default


def split_overrides(overrides: str, sep: str | None = None) -> list[str]:
    """Joined overrides as a list: split at ``sep`` (default: whitespace), and a piece without
    ``=`` (nor a leading ``~``, a deletion) continues the one before -- the rest of a value
    that holds ``sep`` itself: ``"reference.values=[50, 70]"`` (space-joined, the
    ``pmoloc.overrides`` tag) and ``"reference.values=[50,70],seed=1"`` (comma-joined, Hydra's
    ``override_dirname``) each give their two overrides."""
    glue = " " if sep is None else sep
    out: list[str] = []
    for piece in overrides.split(sep):
        if not piece:
            continue
        if out and "=" not in piece and not piece.startswith("~"):
            out[-1] += glue + piece
        else:
            out.append(piece)
    return out


def override_key(override: str) -> str:
    """The key of an override: ``"+controller.sigma_c=0.2"`` -> ``"controller.sigma_c"``."""
    return override.lstrip("~+").split("=", 1)[0]


def is_bookkeeping(override: str) -> bool:
    """Whether an override says where or how a run is logged (``mlflow.*``, ``hydra.*``,
    ``hydra/launcher=...``), not what runs: left out of ``pmoloc.overrides`` and of groups."""
    return override_key(override).replace("/", ".").split(".")[0] in ("mlflow", "hydra")


def group_of(overrides: str) -> tuple[str, int | None]:
    """The group key (sorted overrides without seed, mlflow, hydra) and the seed override."""
    keep, seed = [], None
    for item in split_overrides(overrides):
        if override_key(item) == "seed":
            seed = _int(item.split("=", 1)[-1])
        elif not is_bookkeeping(item):
            keep.append(item)
    return " ".join(sorted(keep)), seed


_NAME_SEED = re.compile(r"[-_ ]?seed[-_=]?(\d+)")


def _name_group(name: str) -> tuple[str, int | None]:
    """Group and seed of a run name: ``a=1, seed=0 | b=2`` (a sweep job) or ``pmoloc-A-seed0``
    (a `` (smoke)`` mark is dropped)."""
    name = name.removesuffix(" (smoke)").replace(" | ", ",").replace(", ", ",")
    if "=" in name:
        return group_of(" ".join(split_overrides(name, ",")))
    match = _NAME_SEED.search(name)
    return _NAME_SEED.sub("", name).strip(), _int(match.group(1)) if match else None


def record_of(run: Any) -> RunRecord:
    """The :class:`RunRecord` of an :class:`mlflow.entities.Run`."""
    tags = run.data.tags
    if OVERRIDES_TAG in tags:
        group, seed = group_of(tags[OVERRIDES_TAG])
    elif tags.get("label"):
        group, seed = tags["label"], None
    else:
        group, seed = _name_group(run.info.run_name or "")
    metrics = {k: float(v) for k, v in run.data.metrics.items() if is_run_level(k)}
    seed = _int(run.data.params.get("seed"), seed)
    job = _int(tags.get(JOB_TAG))
    return RunRecord(
        run.info.run_id, group, seed, run.info.status, metrics, run.info.start_time, job
    )


def _search(client: Any, experiment_ids: list[str], filter_string: str = "") -> list:
    out, token = [], None
    while True:
        page = client.search_runs(experiment_ids, filter_string, max_results=1000, page_token=token)
        out.extend(page)
        if not (token := page.token):
            return out


def child_runs(client: Any, parent_run_id: str) -> list:
    """The runs nested under ``parent_run_id`` (``mlflow.entities.Run``): in the parent's
    experiment, else in any (jobs may log to other experiments).

    Raises:
        AggregateError: no such run.
    """
    try:
        parent = client.get_run(parent_run_id)
    except Exception as exc:
        raise AggregateError(f"no run with id {parent_run_id!r}") from exc
    where = f"tags.mlflow.parentRunId = '{parent_run_id}'"
    runs = _search(client, [parent.info.experiment_id], where)
    if not runs:
        runs = _search(client, [e.experiment_id for e in client.search_experiments()], where)
    return runs


def collect(
    client: Any, parent_run_id: str | None = None, experiment: str | None = None
) -> list[RunRecord]:
    """The runs to aggregate: a parent run's children, or an experiment's leaf runs.

    Args:
        client: an :class:`mlflow.MlflowClient`.
        parent_run_id: take the runs tagged ``mlflow.parentRunId = parent_run_id``.
        experiment: else the experiment's runs that are nobody's parent (and no sweep parent).

    Raises:
        AggregateError: an unknown run or experiment, or no runs.
    """
    if (parent_run_id is None) == (experiment is None):
        raise ValueError("give exactly one of parent_run_id and experiment")
    if parent_run_id is not None:
        runs = child_runs(client, parent_run_id)
        empty = f"run {parent_run_id} has no child runs to aggregate"
    else:
        exp = client.get_experiment_by_name(experiment)
        if exp is None:
            raise AggregateError(f"no experiment named {experiment!r}")
        every = _search(client, [exp.experiment_id])
        parents = {r.data.tags.get("mlflow.parentRunId") for r in every}
        runs = [
            r for r in every if r.info.run_id not in parents and r.data.tags.get("sweep") != "true"
        ]
        empty = f"experiment {experiment!r} has no runs to aggregate"
    if not runs:
        raise AggregateError(empty)
    return sorted((record_of(r) for r in runs), key=lambda r: (r.start_time or 0, r.run_id))
