"""What the closed loop records and returns: every sample (:class:`Timeseries`, streamed to
``timeseries.csv``), the transitions learned from (:class:`Dataset`), and the outcome of each
iteration and of the run (:class:`IterationResult`, :class:`RunResult`). The loop itself is
:mod:`pmoloc.loop`; the columns and metrics are described in docs/metrics.md.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from pmoloc import metrics as M
from pmoloc.errors import warn
from pmoloc.models.scores import METRICS

TIMESERIES_COLUMNS = (
    "t",
    "iteration",
    "reference",
    "angle",
    "pressure",
    "u",
    "u_opt",
    "v",
    "late_ms",
    "u_applied",
)


@dataclass(frozen=True)
class IterationResult:
    """The outcome of one iteration (one reference segment).

    Attributes:
        model_scores: the model's one-step prediction scores on this iteration's transitions
            (:data:`pmoloc.models.scores.METRICS` -> value), ``None`` when the controller
            has no
            probabilistic model (see the module docstring).
    """

    index: int
    reference_peak: float
    tracking_error: float
    relative_error: float
    step: M.StepInfo
    model_time_s: float
    policy_time_s: float
    num_data: int
    model_scores: Mapping[str, float] | None = None
    #: steps of this iteration that held the last random command while the first model was
    #: fitted in the background (``background_learning``, iteration 0 only; a simulator run
    #: without it has a model from the first step, so its iteration 0 differs)
    held_steps: int = 0
    #: mean |r − θ| over the last second of a step (:func:`pmoloc.metrics.steady_state_error`,
    #: deg); NaN for a varying segment
    steady_state_error: float = math.nan

    @property
    def model_metrics(self) -> dict[str, float | None]:
        """Every name of :data:`pmoloc.models.scores.METRICS` -> its value, ``None`` without
        scores (``null`` in ``summary.json``, not logged to MLflow)."""
        scores = self.model_scores or {}
        return {name: scores.get(name) for name in METRICS}


class Timeseries:
    """Every sample of a run; columns as in :data:`TIMESERIES_COLUMNS`.

    Args:
        path: if given, every row is also appended to this CSV file at once (one ``write``
            of the whole line, unbuffered), so a crash or Ctrl-C loses no sample (used by
            the runner for ``timeseries.csv``). If a write fails (a full disk), streaming
            stops: a partly written line is cut off again, the file ends with the last whole
            row, :attr:`error` says why, and every row stays in :attr:`rows`.

    Raises:
        OSError: ``path`` cannot be created, or its header written.
    """

    def __init__(self, path=None) -> None:
        self.rows: list[tuple[float, ...]] = []
        self.path = path
        self.error: str | None = None  #: why streaming to ``path`` stopped, if it did
        self._file = None
        self._size = 0  # bytes of whole lines in the file
        if path is not None:
            self._file = open(path, "wb", buffering=0)  # noqa: SIM115  (closed by close())
            header = (",".join(TIMESERIES_COLUMNS) + "\n").encode()
            try:
                if self._file.write(header) != len(header):
                    raise OSError(errno.ENOSPC, "short write of the header")
            except OSError:
                self._file.close()
                raise
            self._size = len(header)

    def append(self, *row: float) -> None:
        values = tuple(float(v) for v in row)
        self.rows.append(values)
        if self._file is not None:
            self._write(_csv_row(values))

    def _write(self, line: str) -> None:
        data = line.encode()
        try:
            written = self._file.write(data)
            if written != len(data):  # a full disk takes part of the line, then refuses
                raise OSError(errno.ENOSPC, f"short write, {written} of {len(data)} bytes")
            self._size += written
        except OSError as exc:
            self._stop(exc)

    def _stop(self, exc: OSError) -> None:
        rows = len(self.rows) - 1  # the row being written is not in the file
        self.error = f"{self.path}: {exc.strerror or exc} (streaming stopped after {rows} rows)"
        file, self._file = self._file, None
        with contextlib.suppress(OSError):
            os.ftruncate(file.fileno(), self._size)  # no half row at the end
        with contextlib.suppress(OSError):
            file.close()
        warn(f"{self.error}; every sample is kept in memory")

    def close(self) -> None:
        """Close the file; never raises (a failure is :attr:`error`). Idempotent."""
        file, self._file = self._file, None
        if file is not None:
            try:
                file.close()
            except OSError as exc:
                self.error = self.error or f"{self.path}: {exc.strerror or exc}"

    def as_arrays(self) -> dict[str, np.ndarray]:
        data = np.array(self.rows, dtype=float).reshape(-1, len(TIMESERIES_COLUMNS))
        return {name: data[:, j] for j, name in enumerate(TIMESERIES_COLUMNS)}

    def write_csv(self, path) -> None:
        """Write every row to ``path``, replacing it only once the whole file is written.

        Raises:
            OSError: the file could not be written (``path`` is then as it was).
        """
        partial = f"{path}.partial"
        try:
            with open(partial, "w") as f:
                f.write(",".join(TIMESERIES_COLUMNS) + "\n")
                f.writelines(_csv_row(row) for row in self.rows)
            os.replace(partial, path)
        except OSError:
            with contextlib.suppress(OSError):
                os.remove(partial)
            raise


def _csv_row(values: tuple[float, ...]) -> str:
    return ",".join(f"{v:.6g}" for v in values) + "\n"


@dataclass
class RunResult:
    """A whole run: iterations, every sample, and the summary metrics (docs/metrics.md)."""

    iterations: list[IterationResult]
    timeseries: Timeseries
    metrics: M.RunMetrics
    status: str = "FINISHED"
    reason: str = ""


class Dataset:
    """Transitions ``(x_t, u_t, x_{t+1})`` in growing preallocated arrays."""

    def __init__(self, nx: int = 2, nu: int = 1, capacity: int = 1024) -> None:
        self._X = np.empty((capacity, nx))
        self._U = np.empty((capacity, nu))
        self._Y = np.empty((capacity, nx))
        self.n = 0

    def append(self, x: np.ndarray, u: float, y: np.ndarray) -> None:
        if self.n == len(self._X):
            self._X, self._U, self._Y = (
                np.concatenate([a, np.empty_like(a)]) for a in (self._X, self._U, self._Y)
            )
        self._X[self.n], self._U[self.n], self._Y[self.n] = x, u, y
        self.n += 1

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._X[: self.n], self._U[: self.n], self._Y[: self.n]


IterationCallback = Callable[[IterationResult], None]
