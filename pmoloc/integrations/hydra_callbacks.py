"""Hydra callbacks: one MLflow parent run per multirun sweep, the jobs nested under it.

Registered in ``conf/config.yaml`` (``hydra.callbacks.mlflow_sweep``). In a multirun the
callback, in the launching process and before any job starts, creates the experiment and a
parent run and writes its id and the tracking URI to ``<sweep dir>/mlflow_parent_run_id`` and
``mlflow_tracking_uri``; each job (a local process, a joblib worker or a SLURM task) reads them
and nests its run there (:func:`pmoloc.integrations.sweep_job.parent_run_id`), tagged
``pmoloc.job`` = its job number.

**Every job is recorded and the sweep goes on.** A job that fails -- a bad config value, an
error before its run exists, a failed run -- does not raise out of ``run.py``'s task function
(an exception would make Hydra's sweeper stop after the batch, and skip ``on_multirun_end``):
it ends as a FAILED child run with its ``failure_reason``
(:func:`~pmoloc.integrations.sweep_job.record_failed_job` creates a minimal one if the job never
got as far as its own run) and the next job starts.

**The parent never stays RUNNING.** When the sweep ends (:func:`close_sweep`), the children are
read back from the MLflow store (the only place that knows them all: joblib and SLURM jobs run
in other processes), a child still RUNNING (its process died) is marked FAILED, the finished
ones are aggregated over seeds onto the parent (:mod:`pmoloc.analysis.aggregate`: ``aggregate.csv``,
``aggregate.md``, ``aggregate.png``, ``aggregate_pairs.csv``; on an error a warning and the
tag ``aggregate_error`` instead), the counts are logged (metrics ``jobs``, ``jobs_finished``,
``jobs_failed``, ``jobs_killed``; tag ``sweep_summary``, one line also printed) and the parent
ends FINISHED, or FAILED if a job failed. On a signal (``run.py`` calls
:func:`end_open_sweeps`) the children still running are marked KILLED -- a joblib worker is
killed by its pool before it can do it itself -- and the parent ends KILLED, without
aggregation (``python -m pmoloc.aggregate <parent run id>`` does it afterwards). If the
launching process exits any other way with the sweep open, an ``atexit`` hook ends it FAILED.
Closing is shielded from a second signal (:func:`pmoloc.signals.shielded`).

This module and :mod:`pmoloc.integrations.sweep_job` (the job side) are the only ones of
``pmoloc`` that import Hydra.
"""

from __future__ import annotations

import atexit
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from pmoloc.analysis.aggregate import OVERRIDES_TAG, is_bookkeeping
from pmoloc.errors import one_line
from pmoloc.integrations.sweep_job import JOB_TAG, PARENT_FILE, SWEPT_FILE, URI_FILE, swept_keys

log = logging.getLogger(__name__)

#: the parent runs this process opened and has not closed: run id -> tracking URI
_open: dict[str, str] = {}
#: the claims of the sweep directories this process opened (held for the process's life: a
#: second sweep in the same directory is refused while this one runs)
_claims: list[Any] = []
#: how the last sweep of this process ended (``run.py`` exits non-zero if a job failed)
last_summary: SweepSummary | None = None
_atexit_registered = False


@dataclass
class SweepSummary:
    """How a sweep's jobs ended, from its child runs.

    Attributes:
        status: the parent run's status: FINISHED, FAILED or KILLED.
        jobs: child runs (one per job that started).
        finished: FINISHED children.
        failed: ``(job, overrides, reason)`` of every FAILED child, by job number.
        killed: KILLED children.
    """

    status: str
    jobs: int = 0
    finished: int = 0
    failed: list[tuple[str, str, str]] = field(default_factory=list)
    killed: int = 0
    #: the :class:`pmoloc.analysis.aggregate.AggregateResult` of the finished children (``None``:
    # none)
    aggregate: Any = field(default=None, repr=False, compare=False)

    def line(self) -> str:
        """``"2 of 3 jobs finished, 1 failed: job 1 controller.sigma_c=-1: config error: ..."``."""
        text = f"{self.finished} of {self.jobs} jobs finished"
        if self.failed:
            text += f", {len(self.failed)} failed"
        if self.killed:
            text += f", {self.killed} killed"
        if self.status == "KILLED":
            text = f"sweep killed: {text}"
        elif self.status == "FAILED" and not (self.failed or self.killed):
            text = f"sweep failed: {text}"
        details = [
            f"job {job} {overrides}".rstrip() + f": {reason}"
            for job, overrides, reason in self.failed
        ]
        return text + (": " + "; ".join(details) if details else "")


def register_path_resolver() -> None:
    """``${pmoloc.safe:<value>}``: the value as one path component
    (:func:`pmoloc.tracking.paths.safe_name`), for ``hydra.run.dir``. Idempotent."""
    from pmoloc.tracking.paths import safe_name

    if not OmegaConf.has_resolver("pmoloc.safe"):
        OmegaConf.register_new_resolver("pmoloc.safe", safe_name)


class MlflowSweepCallback(Callback):
    """Create and close the parent MLflow run of a multirun sweep; check a single run's
    output directory before Hydra creates it (one line, not Hydra's traceback)."""

    def __init__(self) -> None:
        self.parent: tuple[str, str] | None = None  # (tracking URI, run id): picklable

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        from pmoloc.tracking.tracker import check_writable

        try:
            check_writable(Path(str(config.hydra.run.dir)))
        except Exception as exc:  # a file in the path, a read-only file system, ...
            print(one_line(exc), file=sys.stderr, flush=True)
            raise SystemExit(1) from None

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        from pmoloc.tracking.provenance import export_command
        from pmoloc.tracking.tracker import RunTracker

        try:
            uri = OmegaConf.select(config, "mlflow.tracking_uri")
        except Exception:  # a bad interpolation: reported below, by the tracker
            uri = None
        _import_mlflow(uri)

        global _atexit_registered
        export_command()  # jobs in worker processes (joblib) tag the sweep's command line
        sweep_dir = Path(config.hydra.sweep.dir)
        overrides = " ".join(config.hydra.overrides.task)
        what = " ".join(o for o in config.hydra.overrides.task if not is_bookkeeping(o))
        tracker = None
        try:
            if (sweep_dir / PARENT_FILE).exists():  # a sweep's directory: never merged
                from pmoloc.errors import OutputError

                raise OutputError(
                    sweep_dir,
                    "holds another sweep already (its "
                    f"{PARENT_FILE}): choose another hydra.sweep.dir",
                )
            ml = OmegaConf.to_container(config.mlflow, resolve=True)
            tracker = RunTracker(
                sweep_dir,
                experiment=ml.get("experiment") or "runs",
                run_name=f"sweep {what}".strip(),
                tracking_uri=ml.get("tracking_uri"),
                tags={"sweep": "true", "overrides": overrides},
            )
            (sweep_dir / PARENT_FILE).write_text(tracker.run_id)
            (sweep_dir / URI_FILE).write_text(tracker.tracking_uri)
            (sweep_dir / SWEPT_FILE).write_text("\n".join(swept_keys(config)))
        except Exception as exc:  # no store, no sweep directory: no job has run
            if tracker is not None:
                _end_quietly(tracker.tracking_uri, tracker.run_id, "FAILED", one_line(exc))
            raise SystemExit(f"sweep not started: {one_line(exc)}") from None
        self.parent = (tracker.tracking_uri, tracker.run_id)
        _claims.append(tracker._claim)  # the tracker goes; its claim on the directory stays
        _open[tracker.run_id] = tracker.tracking_uri
        if not _atexit_registered:
            atexit.register(end_open_sweeps, "FAILED", "the sweep's process exited early")
            _atexit_registered = True

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        if self.parent is not None:
            summary = close_sweep(*self.parent)
            print(summary.line(), file=sys.stderr, flush=True)
            print_answer(summary, *self.parent, Path(config.hydra.sweep.dir))


def _import_mlflow(tracking_uri: str | None) -> None:
    """Import MLflow (and its SQL store for a database URI) with the cyclic garbage collector
    paused, then freeze what they allocated (as ``run.py``'s ``preload`` does for a job: the
    parent run is the sweep's first MLflow call, and the collector would traverse MLflow's
    ~300,000 import-time objects again and again, ~0.3 s)."""
    import gc

    from pmoloc.tracking.store import import_mlflow
    from pmoloc.tracking.tracker import default_tracking_uri

    if "mlflow" in sys.modules:
        return
    gc.disable()
    try:
        import_mlflow(tracking_uri or default_tracking_uri())
    except ImportError:  # RunTracker reports it
        pass
    finally:
        gc.freeze()
        gc.enable()


def _client(tracking_uri: str) -> Any:
    from pmoloc.tracking.store import client

    return client(tracking_uri)


def _end_quietly(tracking_uri: str, run_id: str, status: str, reason: str) -> None:
    try:
        client = _client(tracking_uri)
        client.set_tag(run_id, "failure_reason", reason[:5000])
        client.set_terminated(run_id, status)
    except Exception:  # the store itself is gone: the caller's message says why
        pass


def close_sweep(
    tracking_uri: str, run_id: str, early: tuple[str, str] | None = None
) -> SweepSummary:
    """End a sweep's parent run from what its children say (see the module docstring).

    Args:
        tracking_uri: the store of the parent run.
        run_id: the parent run.
        early: ``(status, reason)`` if the sweep ended before its jobs did: ``("KILLED",
            "SIGTERM")`` on a signal, ``("FAILED", ...)`` if the process exits. The parent and
            the children still RUNNING end with that status; nothing is aggregated. ``None``:
            the sweep is over; children still RUNNING are FAILED (their process died).

    Returns:
        The :class:`SweepSummary` (also :data:`last_summary`). Never raises: a store error is
        one warning line, and the parent is still ended if the store allows.
    """
    global last_summary
    from pmoloc.signals import shielded

    _open.pop(run_id, None)
    summary = SweepSummary(early[0] if early else "FAILED")
    with shielded("closing the sweep's MLflow run"):
        try:
            summary = _close(_client(tracking_uri), run_id, early)
        except Exception as exc:
            log.warning("closing sweep run %s failed: %s", run_id, one_line(exc))
            _end_quietly(tracking_uri, run_id, summary.status, one_line(exc))
    last_summary = summary
    return summary


def _close(client: Any, run_id: str, early: tuple[str, str] | None) -> SweepSummary:
    from mlflow.entities import Metric

    from pmoloc.analysis.aggregate import child_runs

    status, reason = early or ("FAILED", "its job ended without ending its run (process died?)")
    children = child_runs(client, run_id)
    orphans = [r for r in children if r.info.status in ("RUNNING", "SCHEDULED")]
    for child in orphans:
        client.set_tag(child.info.run_id, "failure_reason", reason[:5000])
        client.set_terminated(child.info.run_id, status)
    if orphans:
        children = child_runs(client, run_id)
    result = aggregate_sweep(client, run_id) if children and early is None else None
    summary = summarize_children(children, early[0] if early else None)
    summary.aggregate = result
    now = int(time.time() * 1000)
    counts = {
        "jobs": summary.jobs,
        "jobs_finished": summary.finished,
        "jobs_failed": len(summary.failed),
        "jobs_killed": summary.killed,
    }
    client.log_batch(run_id, metrics=[Metric(k, float(v), now, 0) for k, v in counts.items()])
    client.set_tag(run_id, "sweep_summary", summary.line()[:5000])
    if summary.status != "FINISHED":
        why = f"{early[1]}: {summary.line()}" if early else summary.line()
        client.set_tag(run_id, "failure_reason", why[:5000])
    client.set_terminated(run_id, summary.status)
    return summary


def summarize_children(children: list, status: str | None = None) -> SweepSummary:
    """The :class:`SweepSummary` of a sweep's child runs (``mlflow.entities.Run``).

    Args:
        children: the child runs.
        status: the parent's status if the sweep ended early; ``None``: FINISHED, or FAILED
            if a child failed or was killed.
    """

    def job(run: Any) -> tuple[int, str]:
        number = run.data.tags.get(JOB_TAG, "")
        return (int(number) if number.isdigit() else sys.maxsize, run.info.run_id)

    summary = SweepSummary(status or "FINISHED", jobs=len(children))
    for run in sorted(children, key=job):
        ended, tags = run.info.status, run.data.tags
        if ended == "FINISHED":
            summary.finished += 1
        elif ended == "KILLED":
            summary.killed += 1
        else:
            reason = (tags.get("failure_reason") or ended).strip().splitlines()
            summary.failed.append(
                (tags.get(JOB_TAG, "?"), tags.get(OVERRIDES_TAG, ""), reason[0][:300])
            )
    if status is None and (summary.failed or summary.killed):
        summary.status = "FAILED"
    return summary


def release_claims() -> None:
    """Give up the claims of the sweep directories this process opened, which its exit gives
    up otherwise: for a process that goes on after ``run.py``'s command line (``run.status``)."""
    while _claims:
        _claims.pop().release()


def end_open_sweeps(status: str, reason: str) -> int:
    """End every parent run this process opened and has not closed, ``status`` with ``reason``
    (``run.py`` on a signal: ``"KILLED"``; the ``atexit`` hook: ``"FAILED"``), and print each
    one's summary line. Returns how many it ended."""
    ended = 0
    for run_id, uri in list(_open.items()):
        print(close_sweep(uri, run_id, early=(status, reason)).line(), file=sys.stderr, flush=True)
        ended += 1
    return ended


def aggregate_sweep(client_or_uri: Any, run_id: str) -> Any:
    """Aggregate the children of parent run ``run_id`` onto it; never raises.

    Args:
        client_or_uri: an MLflow client of the store, or its tracking URI.
        run_id: the parent run.

    Returns:
        The :class:`pmoloc.analysis.aggregate.AggregateResult`, or ``None`` on an error: then one
        warning line and the tag ``aggregate_error`` on the parent.
    """
    client = _client(client_or_uri) if isinstance(client_or_uri, str) else client_or_uri
    try:
        from pmoloc.analysis.aggregate import aggregate, collect, log_to_run

        result = aggregate(collect(client, parent_run_id=run_id))
        log_to_run(client, run_id, result)
        return result
    except Exception as exc:
        message = one_line(exc)
        log.warning("aggregate of sweep run %s failed: %s", run_id, message)
        try:
            client.set_tag(run_id, "aggregate_error", message[:5000])
        except Exception:  # the store itself is gone: the warning has said it
            pass
        return None


def print_answer(
    summary: SweepSummary, tracking_uri: str, run_id: str, sweep_dir: Path
) -> list[Path]:
    """End a multirun with its answer: write the aggregate into the sweep folder, then print
    where it is (the parent run id, the files) and the aggregate table with its paired
    comparisons, as ``python -m pmoloc.aggregate <parent run id>`` prints them.

    Returns:
        The files written (none if nothing was aggregated, or the folder cannot be written:
        one line says so; the MLflow artifacts of the parent hold the same).
    """
    files: list[Path] = []
    result = summary.aggregate
    if result is not None:
        try:
            files = result.write(sweep_dir)
        except Exception as exc:  # a full disk: the parent run's artifacts have it all
            print(
                f"cannot write the aggregate to {sweep_dir}: {one_line(exc)}",
                file=sys.stderr,
                flush=True,
            )
    where = ", ".join(p.name for p in files)
    lines = [f"MLflow parent run {run_id} (sweep folder {sweep_dir})"]
    if files:
        lines.append(f"aggregate written to {sweep_dir}: {where} (also the parent's artifacts)")
    elif result is None:
        lines.append("no aggregate: no job finished, or aggregating failed (see above)")
    from pmoloc.tracking.tracker import default_tracking_uri

    again = f"python -m pmoloc.aggregate {run_id}"
    if tracking_uri != default_tracking_uri():
        again += f" --tracking-uri {tracking_uri}"
    lines.append(f"again, any time: {again}")
    print("\n".join(lines), flush=True)
    if result is not None:
        print("\n" + result.to_markdown(), flush=True)
    return files


def launched_here() -> bool:
    """Whether this process launched a sweep that is still open (the sequential launcher runs
    its jobs here: a signal to a job is a signal to the sweep; a joblib or SLURM job runs in
    another process)."""
    return bool(_open)
