"""Talking to an MLflow store that other processes share: locks, retries, a background queue.

* :func:`store_creation_lock`: a new SQLite store is created by one process at a time.
* :class:`RetryingClient`: an ``MlflowClient`` whose calls retry while SQLite is locked, with
  one line per lock episode instead of MLflow's tracebacks.
* :class:`QueuedCalls`: MLflow calls made in order by a background thread, so that the
  caller (the control loop) never waits on the store.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pmoloc.errors import StoreError, one_line, warn

SQL_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql")  #: MLflow stores behind SQLAlchemy


def import_mlflow(tracking_uri: str) -> None:
    """Import MLflow, and its SQL store for a database URI (``sqlite:///…``, ``postgresql+…``)
    -- what a run's first MLflow call would import (start-up code imports it with the
    garbage collector paused). Raises ``ImportError`` as the import does."""
    import mlflow  # noqa: F401

    if str(tracking_uri).split(":", 1)[0].split("+", 1)[0] in SQL_SCHEMES:
        import mlflow.store.tracking.sqlalchemy_store  # noqa: F401


try:
    import fcntl
except ImportError:  # not on POSIX: no creation lock
    fcntl = None  # type: ignore[assignment]

RETRY_BUDGET_S = 120.0  #: how long one MLflow call retries while the store is locked, s


def sqlite_path(tracking_uri: str) -> Path | None:
    """The database file of a ``sqlite:///<path>`` URI, else ``None``."""
    if not tracking_uri.startswith("sqlite:///"):
        return None
    path = tracking_uri[len("sqlite:///") :].split("?", 1)[0]
    return Path(path) if path and path != ":memory:" else None


def _is_locked(exc: BaseException) -> bool:
    return "locked" in str(exc).lower()  # MlflowException wrapping sqlite3.OperationalError


class _QuietSqlErrors(logging.Filter):
    """Drops MLflow's ERROR record, with a traceback, for every failed SQL statement
    (``mlflow.store.db.utils``: "SQLAlchemy database error"): the error itself reaches the
    caller, which reports it in one line (a lock: :class:`RetryingClient`)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("SQLAlchemy database error")


_QUIET = _QuietSqlErrors()


def client(tracking_uri: str, budget_s: float | None = None) -> RetryingClient:
    """An ``MlflowClient`` of ``tracking_uri`` with retries (:class:`RetryingClient`)."""
    import mlflow

    return RetryingClient(mlflow.MlflowClient(tracking_uri=tracking_uri),
                          RETRY_BUDGET_S if budget_s is None else budget_s)  # fmt: skip


class RetryingClient:
    """An ``MlflowClient`` whose calls retry while the SQLite store is locked.

    Parallel jobs (joblib, SLURM) share one SQLite file; SQLite allows one writer at a time
    and a busy writer makes the others fail with "database is locked" (after SQLite's own 20 s
    busy wait). Each call is retried with backoff for up to ``budget_s`` seconds, so that no
    run or metric is lost; one line on stderr says so per lock episode (until a call
    succeeds again), no traceback. Beyond the budget the call raises
    :class:`~pmoloc.errors.StoreError`.

    Args:
        client: the client.
        budget_s: how long one call retries while the store is locked, s.
        uri: the store's URI, for messages (default: the client's).
    """

    def __init__(
        self, client: Any, budget_s: float = RETRY_BUDGET_S, uri: str | None = None
    ) -> None:
        self._client, self._budget = client, float(budget_s)
        self._uri = uri or str(getattr(client, "tracking_uri", "") or "")
        self._locked = False  # in a lock episode: its line has been printed
        logging.getLogger("mlflow.store.db.utils").addFilter(_QUIET)  # idempotent

    @property
    def without_retries(self) -> Any:
        """The client itself (its calls fail at once on a locked store)."""
        return self._client

    def __getattr__(self, name: str):
        if name.startswith("_"):  # no proxying of private/dunder lookups (pickling, copying)
            raise AttributeError(name)
        fn = getattr(self._client, name)
        if not callable(fn):
            return fn

        def call(*args, **kwargs):
            start, delay = time.monotonic(), 0.05
            while True:
                try:
                    out = fn(*args, **kwargs)
                except Exception as exc:
                    if not _is_locked(exc):
                        raise
                    if not self._locked:
                        self._locked = True
                        budget = f"{self._budget:.0f} s"
                        warn(f"MLflow store {self._uri} locked: retrying for up to {budget}")
                    left = self._budget - (time.monotonic() - start)
                    if left <= 0:
                        raise StoreError(
                            self._uri, f"locked for more than {self._budget:.0f} s"
                        ) from exc
                    time.sleep(min(delay, left))
                    delay = min(2 * delay, 5.0)
                else:
                    self._locked = False
                    return out

        return call


class QueuedCalls:
    """MLflow calls made in order by one background thread: callers only enqueue.

    A call that fails is skipped (its error kept in :attr:`error`, ``on_error`` told once);
    once the store stays locked beyond the client's budget the store is given up: the calls
    still queued are dropped (counted in :attr:`dropped`), not retried one by one.
    """

    def __init__(self, client: RetryingClient, on_error) -> None:
        self.client, self.on_error = client, on_error
        self.error: str | None = None  #: the first failure, one line
        self.dropped = 0  #: calls not made (failed, or dropped after giving up)
        self._gave_up = False
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="pmoloc-mlflow", daemon=True)
        self._thread.start()

    def call(self, method: str, *args: Any, **kwargs: Any) -> None:
        """Queue ``client.<method>(*args, **kwargs)``; returns at once."""
        self._queue.put((method, args, kwargs))

    def close(self, timeout: float) -> bool:
        """Make the queued calls, then stop; wait at most ``timeout`` s. Did it finish?"""
        self._queue.put(None)
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            method, args, kwargs = item
            if self._gave_up:
                self.dropped += 1
                continue
            try:
                getattr(self.client, method)(*args, **kwargs)
            except Exception as exc:  # the run goes on; end() reports what MLflow misses
                self._gave_up = isinstance(exc, StoreError)
                self.dropped += 1
                if self.error is None:
                    self.error = f"{method}: {one_line(exc)}"
                    self.on_error(self.error)


@contextlib.contextmanager
def store_creation_lock(tracking_uri: str) -> Iterator[None]:
    """Hold an exclusive lock on ``<db>.lock`` while a SQLite store is opened.

    MLflow creates the schema of a new SQLite file when a client first opens it; two processes
    doing so at once collide (``CircularDependencyError``, ``table ... already exists``). With
    the lock they open it one after the other. Nothing happens for other stores, off POSIX,
    or where the lock file cannot be created (MLflow then reports the directory itself).
    """
    path = sqlite_path(tracking_uri)
    lock = None
    if path is not None and fcntl is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            lock = open(f"{path}.lock", "a")  # noqa: SIM115  (closed below)
        except OSError:
            lock = None
    if lock is None:
        yield
        return
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
