"""Inside a job of a multirun sweep (:mod:`pmoloc.integrations.hydra_callbacks` opens and
closes the sweep): the job's number, run name and overrides, the sweep's parent run it nests
under, and the FAILED child run of a job that failed before its own run existed. See
docs/sweeps.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from pmoloc.analysis.aggregate import OVERRIDES_TAG, is_bookkeeping, override_key, split_overrides

#: the files of a sweep's directory the launching process writes for its jobs
PARENT_FILE = "mlflow_parent_run_id"
URI_FILE = "mlflow_tracking_uri"  #: the parent's tracking URI, for jobs that record a failure
SWEPT_FILE = "swept_keys"  #: the keys a multirun varies, one per line (for child run names)
JOB_TAG = "pmoloc.job"  #: a sweep child's Hydra job number
#: the config key of a job whose overrides do not compose (:mod:`hydra_plugins.pmoloc_sweeper`
#: puts it in their place): the job records itself as FAILED with the reason
INVALID_JOB_KEY = "pmoloc_invalid_job"


def swept_keys(config: DictConfig) -> list[str]:
    """The keys a multirun varies: its command-line overrides that Hydra's parser reads as a
    sweep (``a=1,2``, ``range(...)``, ``choice(...)``, ``interval(...)``, ``glob(...)``; a list
    value ``a=[1,2]`` is one value) and the sweeper's ``params`` (a ``sweep=`` config's)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    keys = []
    for override in OverridesParser.create().parse_overrides(list(config.hydra.overrides.task)):
        if override.is_sweep_override():
            keys.append(override.key_or_group)
    params = OmegaConf.select(config, "hydra.sweeper.params") or {}
    return keys + [k for k in params if k not in keys]


def child_run_name(override_dirname: str, swept: list[str]) -> str:
    """A sweep child's run name: the swept keys first (in sweep order), then the rest.

    ``"actuator=B,controller=ilmpc,seed=2,smoke=True"`` with ``swept = ["controller", "seed"]``
    -> ``"controller=ilmpc, seed=2 | actuator=B, smoke=True"``: the MLflow runs table cuts
    long names, so what tells the children apart comes first. A value with a comma
    (``values=[50,70]``) stays whole (:func:`pmoloc.analysis.aggregate.split_overrides`).
    """
    merged = split_overrides(override_dirname, ",")
    rank = {k: n for n, k in enumerate(swept)}
    first = sorted(
        (i for i in merged if override_key(i) in rank), key=lambda i: rank[override_key(i)]
    )
    rest = [i for i in merged if override_key(i) not in rank]
    return ", ".join(first) + (" | " + ", ".join(rest) if rest and first else ", ".join(rest))


def _multirun_job() -> Any:
    """Hydra's config of the current job if it is a multirun job, else ``None``."""
    try:
        hc = HydraConfig.get()
    except ValueError:  # not under Hydra
        return None
    return hc if hc.mode == RunMode.MULTIRUN else None


def in_multirun() -> bool:
    """Whether this is a job of a Hydra multirun."""
    return _multirun_job() is not None


def job_number() -> str | None:
    """The current multirun job's number (``hydra.job.num``), else ``None``."""
    hc = _multirun_job()
    return None if hc is None else str(hc.job.num)


def task_overrides() -> str:
    """The job's task overrides joined by spaces, without ``mlflow.*``/``hydra.*`` keys
    (:func:`pmoloc.analysis.aggregate.is_bookkeeping`).

    Tagged on every run as ``pmoloc.overrides``: :mod:`pmoloc.analysis.aggregate` groups runs by it.
    """
    overrides = HydraConfig.get().overrides.task
    return " ".join(o for o in overrides if not is_bookkeeping(o))[:5000]


def sweep_child_name() -> str | None:
    """The run name of the current multirun job (:func:`child_run_name`), else ``None``."""
    hc = _multirun_job()
    if hc is None:
        return None
    path = Path(hc.sweep.dir) / SWEPT_FILE
    swept = path.read_text().split() if path.exists() else []
    return child_run_name(hc.job.override_dirname, swept)


def _sweep_file(name: str) -> str | None:
    hc = _multirun_job()
    if hc is None:
        return None
    path = Path(hc.sweep.dir) / name
    return path.read_text().strip() if path.exists() else None


def parent_run_id() -> str | None:
    """The sweep's parent run id inside a multirun job, else ``None``."""
    return _sweep_file(PARENT_FILE)


def record_failed_job(reason: str, tags: Mapping[str, str] | None = None) -> str | None:
    """Make sure the current multirun job has a child run, FAILED with ``reason`` if it is new.

    A job that failed before its run existed (a bad config value) gets a minimal child run:
    its name, the code identity, ``pmoloc.overrides``, ``pmoloc.job``, ``failure_reason``,
    ended FAILED -- in the parent's experiment. A job whose run exists already (the runner
    ended it) is left alone. Outside a multirun nothing happens.

    Args:
        reason: one line, e.g. ``"config error: controller.sigma_c: must be > 0, got -1.0"``.
        tags: more tags for a new run.

    Returns:
        The id of the run created, else ``None``.

    Raises:
        Exception: the store's error if it cannot be reached.
    """
    parent, uri, job = parent_run_id(), _sweep_file(URI_FILE), job_number()
    if parent is None or uri is None or job is None:
        return None
    from pmoloc.analysis.aggregate import child_runs
    from pmoloc.tracking.provenance import run_tags
    from pmoloc.tracking.store import client as store_client
    from pmoloc.tracking.tracker import MLFLOW_PARENT_RUN_ID, MLFLOW_RUN_NAME

    client = store_client(uri)
    if any(r.data.tags.get(JOB_TAG) == job for r in child_runs(client, parent)):
        return None
    all_tags = {
        **run_tags(),
        MLFLOW_RUN_NAME: sweep_child_name() or f"job {job}",
        MLFLOW_PARENT_RUN_ID: parent,
        JOB_TAG: job,
        OVERRIDES_TAG: task_overrides(),
        **(tags or {}),
        "failure_reason": reason[:5000],
    }
    experiment_id = client.get_run(parent).info.experiment_id
    run_id = client.create_run(experiment_id, tags=all_tags).info.run_id
    client.set_terminated(run_id, "FAILED")
    return run_id


def encode_invalid_job(overrides: list[str], reason: str) -> str:
    """The override that stands in for a job whose ``overrides`` do not compose: a job that
    composes (the base config) and then records itself FAILED with ``reason``
    (:func:`decode_invalid_job`). Base64: no quoting or interpolation in Hydra's grammar."""
    import base64
    import json

    kept = " ".join(o for o in overrides if not is_bookkeeping(o))  # as task_overrides()
    data = json.dumps({"reason": reason, "overrides": kept})
    return f"+{INVALID_JOB_KEY}={base64.b32encode(data.encode()).decode().rstrip('=')}"


def decode_invalid_job(value: str) -> tuple[str, str]:
    """``(reason, overrides)`` of :func:`encode_invalid_job`'s value."""
    import base64
    import json

    text = str(value)
    data = json.loads(base64.b32decode(text + "=" * (-len(text) % 8)).decode())
    return str(data["reason"]), str(data["overrides"])
