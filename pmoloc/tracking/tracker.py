"""Experiment tracking: one :class:`RunTracker` per run writes the MLflow run (through an
:class:`mlflow.MlflowClient`, no global active run; a child run is a ``parent_run_id`` tag) and
the same files in the run's output directory. The names, nesting and artifacts are in
docs/conventions.md, what happens when the store or the disk fails in docs/faults.md.

The control loop never waits on the store: the run is created before the loop starts (a bad,
read-only, corrupt or locked store is a :class:`~pmoloc.errors.StoreError` then), and after
that every MLflow call is queued and drained in order by one background thread
(:mod:`pmoloc.tracking.store`: locks, retries, the queue). Files first: ``summary.json`` and
``timeseries.csv`` are written before anything else is logged at the end, and only a lost
measurement (not a lost figure) fails the run.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pmoloc.errors import OutputError, StoreError, one_line, warn
from pmoloc.results import IterationResult, RunResult
from pmoloc.tracking.experiments import (
    EXPERIMENT_KIND,
    MLFLOW_PARENT_RUN_ID,
    MLFLOW_RUN_NAME,
    Metric,
    Param,
    get_or_create_experiment,
    mlflow,
    retire_empty_default,
    run_status,
)
from pmoloc.tracking.paths import DirClaim, write_text_atomic
from pmoloc.tracking.provenance import PROJECT_ROOT, run_tags
from pmoloc.tracking.store import (
    HOST_TAG,
    OUTPUT_DIR_TAG,
    RETRY_BUDGET_S,
    QueuedCalls,
    RetryingClient,
    check_store_uri,
    default_tracking_uri,
    host_name,
    repair_runs,
    store_creation_lock,
)
from pmoloc.tracking.summary import (
    METRIC_DIGITS,
    defined_step,
    iteration_row,
    significant,
    strict_json,
    summary_dict,
)

__all__ = [  # the run tracker; the rest is defined in the modules it imports from
    "DRAIN_TIMEOUT_S",
    "EXPERIMENT_KIND",
    "FATAL_PROBLEMS",
    "METRIC_DIGITS",
    "MLFLOW_PARENT_RUN_ID",
    "MLFLOW_RUN_NAME",
    "RETRY_BUDGET_S",
    "PROJECT_ROOT",
    "RetryingClient",
    "RunTracker",
    "check_writable",
    "default_tracking_uri",
    "flatten",
    "get_or_create_experiment",
    "iteration_row",
    "retire_empty_default",
    "strict_json",
    "summary_dict",
]

#: how long :meth:`RunTracker.end` waits for the queue to drain, s (a call in flight may retry
#: for RETRY_BUDGET_S, plus SQLite's own 20 s busy wait inside its last attempt)
DRAIN_TIMEOUT_S = RETRY_BUDGET_S + 60.0
#: output problems that lose a measurement: they fail a run that otherwise finished
FATAL_PROBLEMS = ("summary_error", "timeseries_error", "tracking_error")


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


def check_writable(directory: Path) -> None:
    """Create ``directory`` (and parents) and check that files can be written in it.

    Raises:
        OutputError: naming the directory, if not.
    """
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError as exc:
        raise OutputError(directory, f"cannot write there ({exc.strerror or exc})") from exc


class RunTracker:
    """Log one run to MLflow and to ``output_dir`` (see the module docstring).

    Args:
        output_dir: where ``summary.json``, ``timeseries.csv`` and figures are written.
        experiment: MLflow experiment name (created if missing).
        run_name: MLflow run name.
        tracking_uri: MLflow tracking URI; default :func:`default_tracking_uri`.
        parent_run_id: make this run a nested child of that run.
        tags: extra MLflow tags, on top of the code identity of
        :func:`pmoloc.tracking.provenance.run_tags`
            (git commit, dirty flag, command line, user, package version).
        retry_budget_s: how long an MLflow call retries while the store is locked, s.

    Raises:
        OutputError: ``output_dir`` cannot be written (before anything is logged).
        StoreError: the store cannot be used (a bad URI; a read-only, corrupt or locked
            database); no MLflow run is left behind.
    """

    def __init__(
        self,
        output_dir: str | Path,
        experiment: str,
        run_name: str,
        tracking_uri: str | None = None,
        parent_run_id: str | None = None,
        tags: Mapping[str, str] | None = None,
        retry_budget_s: float = RETRY_BUDGET_S,
    ) -> None:
        self._claim: DirClaim | None = None  # the output directory, held until end()
        self.output_dir = Path(output_dir)
        check_writable(self.output_dir)
        self.tracking_uri = tracking_uri or default_tracking_uri()
        check_store_uri(self.tracking_uri)  # a permanent fault is one line now, not retried
        try:  # one run writes a directory at a time: a second one is refused, not merged
            self._claim = DirClaim(self.output_dir)
        except OSError as exc:
            raise OutputError(self.output_dir, str(exc)) from None
        #: output problems, MLflow tag -> one line (tagged, and in summary.json, by end())
        self.problems: dict[str, str] = {}
        self.summary: dict[str, Any] | None = None  #: what summary.json holds (after save())
        self.status, self.reason = "RUNNING", ""  #: how the run ended (after end())
        all_tags = {**run_tags(), MLFLOW_RUN_NAME: run_name, **(tags or {})}
        if parent_run_id:
            all_tags[MLFLOW_PARENT_RUN_ID] = parent_run_id
        # where the run's files are, for a later repair if the store cannot be ended now
        all_tags.update({OUTPUT_DIR_TAG: str(self.output_dir.resolve()), HOST_TAG: host_name()})
        try:
            with store_creation_lock(self.tracking_uri):
                client = mlflow.MlflowClient(tracking_uri=self.tracking_uri)
                self.client = RetryingClient(client, retry_budget_s, self.tracking_uri)
                self.experiment_id = get_or_create_experiment(
                    self.client, experiment, self.tracking_uri
                )
            repair_runs(self.client.without_retries, quiet=True)  # runs a dead store left open
            self.run_id = self.client.create_run(self.experiment_id, tags=all_tags).info.run_id
        except StoreError:
            self._release()
            raise
        except Exception as exc:  # MLflow's and SQLAlchemy's errors: one line naming the URI
            self._release()
            raise StoreError(self.tracking_uri, f"cannot be used: {one_line(exc)}") from exc
        self._writer = QueuedCalls(self.client, self._tracking_failed)
        self.ended = False

    # ---------------------------------------------------------------- during the run
    def log_config(self, config: Mapping[str, Any], config_yaml: str) -> None:
        """Flattened params (in batches of 100, MLflow's limit) and ``config.yaml``.

        Only the values a run uses become params: ``actuator.tuning`` (the actuator's defaults,
        interpolated into ``controller.*``, where they are logged) is left out.

        Raises:
            OutputError: ``config.yaml`` cannot be written to ``output_dir``.
        """
        used = {
            **config,
            "actuator": {
                k: v for k, v in dict(config.get("actuator") or {}).items() if k != "tuning"
            },
        }
        params = [Param(k, v[:6000]) for k, v in flatten(used).items()]
        path = self.output_dir / "config.yaml"
        try:
            path.write_text(config_yaml)
        except OSError as exc:
            raise OutputError(path, f"cannot be written ({exc.strerror or exc})") from exc
        for i in range(0, len(params), 100):
            self._writer.call("log_batch", self.run_id, params=params[i : i + 100])
        self.log_file(path)  # the file just written (log_text would write a temporary copy)

    def log_metrics(self, metrics: Mapping[str, float | None], step: int = 0) -> None:
        """Log ``metrics`` at ``step``, rounded to :data:`METRIC_DIGITS` significant digits
        (the UI shows stored values as they are; ``summary.json`` keeps full precision).
        ``None`` (undefined) and ±inf are not logged (MLflow would store inf as ±1.8e308);
        NaN is (MLflow keeps it as NaN: "a step that never settles"). Queued: returns at once."""
        now = int(time.time() * 1000)
        batch = [
            Metric(k, significant(float(v)), now, step)
            for k, v in metrics.items()
            if v is not None and not math.isinf(float(v))
        ]
        if batch:
            self._writer.call("log_batch", self.run_id, metrics=batch)

    def log_iteration(self, res: IterationResult) -> None:
        """Per-iteration metrics at ``step = i``: the names of docs/metrics.md, timings and the
        model's one-step scores (``model_nlpd``, ``model_rmse_deg``, ``model_coverage95``, ...,
        :mod:`pmoloc.analysis.diagnostics`; not logged when the controller has no model). Queued."""
        step = defined_step(res.step.rise_time_s, res.step.settling_time_s, res.step.overshoot_pct)
        self.log_metrics(
            {
                "tracking_error": res.tracking_error,
                "relative_error": res.relative_error,
                "iteration_model_time_s": res.model_time_s,
                "iteration_policy_time_s": res.policy_time_s,
                "iteration_rise_time_s": step[0],
                "iteration_settling_time_s": step[1],
                "iteration_overshoot_pct": step[2],
                "num_data": res.num_data,
                **res.model_metrics,  # None (no model) is skipped
            },
            step=res.index,
        )

    def log_figure(self, figure, name: str) -> None:
        """Save ``figure`` as ``name`` in ``output_dir`` (drawn once) and log that file.

        Raises:
            OSError: the file cannot be written (the caller decides: see
                :func:`pmoloc.runner.run_experiment`).
        """
        path = self.output_dir / name
        try:
            figure.savefig(path, dpi=120)
        except BaseException:
            with contextlib.suppress(OSError):
                path.unlink(missing_ok=True)  # no half-written image
            raise
        self.log_file(path)

    def log_file(self, path: Path, artifact_path: str | None = None) -> None:
        """Log the file ``path`` as an artifact (in the folder ``artifact_path``). Queued."""
        if artifact_path is None:
            self._writer.call("log_artifact", self.run_id, str(path))
        else:
            self._writer.call("log_artifact", self.run_id, str(path), artifact_path)

    def log_text(self, text: str, name: str) -> None:
        """Log ``text`` as the artifact ``name``. Queued."""
        self._writer.call("log_text", self.run_id, text, name)

    def set_tag(self, key: str, value: str) -> None:
        """Set the MLflow tag ``key`` of the run. Queued."""
        self._writer.call("set_tag", self.run_id, key, str(value)[:5000])

    def problem(self, tag: str, message: str) -> None:
        """Record an output problem: one warning line now, the tag ``tag`` (and a key of
        ``summary.json``) at :meth:`end`; one of :data:`FATAL_PROBLEMS` fails the run."""
        warn(message)
        previous = self.problems.get(tag)
        self.problems[tag] = f"{previous}; {message}" if previous else message

    def _tracking_failed(self, error: str) -> None:
        warn(
            f"MLflow logging failed ({error}); the run goes on, everything is written to "
            f"{self.output_dir}"
        )

    # ---------------------------------------------------------------- at the end
    def save(
        self,
        result: RunResult,
        extra: Mapping[str, Any] | None = None,
        metrics: Mapping[str, float | None] | None = None,
    ) -> dict[str, Any]:
        """Files first: write ``summary.json`` and ``timeseries.csv``, then log (queued) the
        per-run metrics (with ``metrics``, more of them, in the same batch) and both files. A
        file that cannot be written is a problem (``summary_error``, ``timeseries_error``),
        not an exception. Returns the summary."""
        self.summary = summary_dict(result, extra)
        summary_path = self.output_dir / "summary.json"
        try:  # whole or not at all: a full disk leaves no 0-byte summary.json
            write_text_atomic(summary_path, strict_json(self.summary))
        except OSError as exc:
            text = strict_json(self.summary)
            where = self._rescue("summary.json", lambda p: write_text_atomic(p, text))
            self.problem("summary_error", f"{summary_path}: {exc.strerror or exc}{where}")
        series_path = self.output_dir / "timeseries.csv"
        ts = result.timeseries
        if ts.path is None or Path(ts.path) != series_path or ts.error:
            try:  # not streamed there during the run, or the stream stopped (a full disk)
                ts.write_csv(series_path)
            except OSError as exc:
                where = self._rescue("timeseries.csv", ts.write_csv)
                self.problem("timeseries_error", f"{series_path}: {exc.strerror or exc}{where}")
        run_metrics = result.metrics.to_dict()
        final = ("rise_time_s", "settling_time_s", "overshoot_pct")
        run_metrics.update(
            zip(final, defined_step(*(run_metrics.get(k) for k in final)), strict=True)
        )
        self.log_metrics({**run_metrics, **(metrics or {})})
        for tag, path in (("summary_error", summary_path), ("timeseries_error", series_path)):
            if tag not in self.problems:
                self.log_file(path)
        return self.summary

    def _rescue(self, name: str, write) -> str:
        """Write ``name`` with ``write(path)`` wherever there is room when the output
        directory has none: a directory of its own under the system's temporary directory
        (another file system, usually), logged from there to MLflow's artifact store. Returns
        the words for the problem's line (where the file is, or that nothing had room)."""
        for base in (os.environ.get("PMOLOC_RESCUE_DIR"), tempfile.gettempdir()):
            if not base:
                continue
            try:
                directory = Path(base) / f"pmoloc-rescue-{self.run_id}"
                directory.mkdir(parents=True, exist_ok=True)
                write(directory / name)
            except OSError:
                continue
            self.log_file(directory / name)
            return f"; kept in {directory / name} and logged to MLflow"
        return "; no file system had room: kept in memory only"

    def end(self, status: str = "FINISHED", reason: str = "") -> tuple[str, str]:
        """End the MLflow run with ``status`` (FINISHED, FAILED, KILLED); idempotent.

        Waits for the queued calls, at most :data:`DRAIN_TIMEOUT_S` s. A fatal problem (see
        :data:`FATAL_PROBLEMS`: a file or MLflow missing a measurement) turns FINISHED into
        FAILED with the reason; the problems become tags and, if :meth:`save` ran, keys of
        ``summary.json`` (rewritten with the final status).

        Returns:
            The final ``(status, reason)``, also in :attr:`status` and :attr:`reason`.
        """
        if self.ended:
            return self.status, self.reason
        self.ended = True
        status, reason = self._final(status, reason)
        self._queue_end(status, reason)
        drained = self._writer.close(DRAIN_TIMEOUT_S)
        if not drained:
            late = f"the store did not catch up within {DRAIN_TIMEOUT_S:.0f} s"
            self.problem("tracking_error", f"MLflow logging incomplete: {late}")
        elif self._writer.error is not None:  # its warning has been printed
            error, failed = self._writer.error, f"{self._writer.dropped} call(s) not made"
            self.problems["tracking_error"] = f"MLflow logging incomplete ({failed}): {error}"
        if "tracking_error" in self.problems:
            status, reason = self._final(status, reason)
            if drained:  # once more, directly and without retrying: the tags and the status
                with contextlib.suppress(Exception):
                    self._end_run(self.client.without_retries, status, reason)
        if self.summary is not None and self.problems:
            self.summary.update(status=status, reason=reason, **self.problems)
            with contextlib.suppress(OSError):
                write_text_atomic(self.output_dir / "summary.json", strict_json(self.summary))
        self.status, self.reason = status, reason
        self._release()
        return status, reason

    def _release(self) -> None:
        claim = self._claim
        if claim is not None:
            claim.release()

    def _final(self, status: str, reason: str) -> tuple[str, str]:
        fatal = [self.problems[t] for t in FATAL_PROBLEMS if t in self.problems]
        if status == "FINISHED" and fatal:
            return "FAILED", "; ".join(fatal)
        return status, reason

    def _queue_end(self, status: str, reason: str) -> None:
        for tag, message in self.problems.items():
            self.set_tag(tag, message)
        if reason:
            self.set_tag("failure_reason", reason)
        self._writer.call("set_terminated", self.run_id, status=run_status(status))

    def _end_run(self, client: Any, status: str, reason: str) -> None:
        for tag, message in self.problems.items():
            client.set_tag(self.run_id, tag, message[:5000])
        if reason:
            client.set_tag(self.run_id, "failure_reason", reason[:5000])
        client.set_terminated(self.run_id, status=run_status(status))
