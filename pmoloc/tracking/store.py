"""Talking to an MLflow store that other processes share: locks, retries, a background queue.

* :func:`store_creation_lock`: a new SQLite store is created by one process at a time.
* :class:`RetryingClient`: an ``MlflowClient`` whose calls retry while SQLite is locked, with
  one line per lock episode instead of MLflow's tracebacks.
* :class:`QueuedCalls`: MLflow calls made in order by a background thread, so that the
  caller (the control loop) never waits on the store.
* :func:`check_store_uri`: a store that can never work (an in-memory SQLite database, a
  directory, a path under ``/proc``, a host name that does not resolve) is one line at once;
  only a lock (and a server that refuses connections: MLflow's own retries) is transient.
* :func:`repair_runs`: a run left RUNNING because the store could not be written at its end
  (a full disk, a server gone) is ended from its files at the next start on that store, or
  by ``python -m pmoloc.store repair``.

    python -m pmoloc.store repair [--tracking-uri URI]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import queue
import socket
import sqlite3
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from pmoloc.errors import StoreError, one_line, warn
from pmoloc.tracking.paths import is_claimed
from pmoloc.tracking.provenance import PROJECT_ROOT


def default_tracking_uri(root: Path = PROJECT_ROOT) -> str:
    """``$MLFLOW_TRACKING_URI`` if set, else the embedded SQLite store at the project root."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{(root / 'mlflow.db').resolve()}"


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


#: file systems whose files are not storage: a database there can never work
VIRTUAL_FS = ("/proc", "/sys", "/dev")
OUTPUT_DIR_TAG = "pmoloc.output_dir"  #: MLflow tag: the run's output directory (absolute)
HOST_TAG = "pmoloc.host"  #: MLflow tag: the host whose process writes the run


def host_name() -> str:
    """This machine's name (the :data:`HOST_TAG` of its runs)."""
    return socket.gethostname()


def check_store_uri(tracking_uri: str) -> None:
    """Refuse at once, in one line, a store that cannot work whatever the wait.

    MLflow retries a SQLite file it cannot open for ~2 min (a directory, a path under
    ``/proc``) and an HTTP host it cannot resolve for ~4 min; those are permanent faults.
    ``sqlite://`` and ``sqlite:///:memory:`` are accepted by MLflow and then fail with "no
    such table: runs" (each connection gets its own empty database). A locked database, a
    server that refuses connections (restarting) are transient: left to the retries.

    Raises:
        StoreError: naming the URI and the fault.
    """
    uri = str(tracking_uri)
    scheme = uri.split(":", 1)[0].split("+", 1)[0].lower() if ":" in uri else ""
    if scheme == "sqlite":
        path = sqlite_path(uri)
        if path is None:
            raise StoreError(
                uri,
                "an in-memory SQLite database cannot hold MLflow's runs "
                "(each connection is a new, empty database): give a file, "
                "sqlite:///<path>/mlflow.db",
            )
        _check_sqlite_file(uri, path)
    elif scheme in ("http", "https"):
        host = urlsplit(uri).hostname
        if not host:
            raise StoreError(uri, "no host name in the URI")
        try:
            socket.getaddrinfo(host, None)
        except socket.gaierror as exc:
            if exc.errno != getattr(socket, "EAI_AGAIN", None):  # "try again": transient
                why = f"host {host!r} cannot be resolved ({exc.strerror})"
                raise StoreError(uri, why) from None
        except UnicodeError as exc:
            raise StoreError(uri, f"host {host!r} is not a valid name ({exc})") from None


def _check_sqlite_file(uri: str, path: Path) -> None:
    full = path.expanduser().absolute()
    if any(str(full) == fs or str(full).startswith(fs + "/") for fs in VIRTUAL_FS):
        raise StoreError(uri, f"{full} is on a virtual file system ({full.parts[1]}), not storage")
    if full.exists() and not full.is_file():
        kind = "a directory" if full.is_dir() else "not a regular file"
        raise StoreError(uri, f"{full} is {kind}: expected a SQLite database file")
    parent = next((p for p in full.parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise StoreError(uri, f"{parent} is not a directory")
    if not full.exists():
        return  # created (with its directories) by the first client
    try:  # opening is what MLflow would retry: a file that cannot be opened never will be
        con = sqlite3.connect(f"file:{full}?mode=ro", uri=True, timeout=0)
        try:
            con.execute("SELECT count(*) FROM sqlite_master").fetchone()
        finally:
            con.close()
    except sqlite3.Error as exc:
        if not _is_locked(exc):
            raise StoreError(uri, f"cannot be used: {one_line(exc)}") from None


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

    return RetryingClient(
        mlflow.MlflowClient(tracking_uri=tracking_uri),
        RETRY_BUDGET_S if budget_s is None else budget_s,
    )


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


# ---------------------------------------------------------------- repair
def _summary_of(directory: Path) -> dict[str, Any] | None:
    """The ``summary.json`` of a run's directory, or ``None`` (missing, unreadable, half)."""
    try:
        data = json.loads((directory / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def stale_runs(client: Any) -> list[tuple[Any, str]]:
    """The runs of the store marked RUNNING whose process is gone, with the reason to end them.

    A run is judged only by this host (tag :data:`HOST_TAG`) and only if its output
    directory (tag :data:`OUTPUT_DIR_TAG`) exists: its claim
    (:class:`pmoloc.tracking.paths.DirClaim`)
    held means the run is alive; otherwise its ``summary.json`` says how it ended, and
    without one the process died before its end (``kill -9``, the OOM killer). A run listed
    RUNNING whose claim is free is read again before it is judged: it may have ended between
    the listing and the claim's check (another sweep on the store, finishing).
    """
    host = host_name()
    ids = [e.experiment_id for e in client.search_experiments()]
    out: list[tuple[Any, str]] = []
    token = None
    while ids:
        page = client.search_runs(
            ids, "attributes.status = 'RUNNING'", max_results=1000, page_token=token
        )
        for run in page:
            tags = run.data.tags
            directory = tags.get(OUTPUT_DIR_TAG)
            if tags.get(HOST_TAG) != host or not directory or not Path(directory).is_dir():
                continue
            if is_claimed(directory):
                continue
            # the page may predate the run's end: its owner ends it in the store before it
            # releases the claim, so read once more now that the claim is found free
            if client.get_run(run.info.run_id).info.status != "RUNNING":
                continue
            summary = _summary_of(Path(directory))
            if summary is None:
                why = f"its process ended without a result (no summary.json in {directory})"
            else:
                said = str(summary.get("status", "?"))
                said += f": {summary['reason']}" if summary.get("reason") else ""
                why = (
                    f"the store could not be written at the run's end; its files "
                    f"({directory}/summary.json) say {said}"
                )
            out.append((run, why))
        token = page.token
        if not token:
            break
    return out


def repair_runs(client: Any, quiet: bool = False) -> int:
    """End every stale run of the store (:func:`stale_runs`) FAILED, with the reason as its
    ``failure_reason`` tag; one line each unless ``quiet``. Returns how many were repaired.
    Never raises on a run that cannot be ended (the next start tries again)."""
    repaired = 0
    for run, why in stale_runs(client):
        try:
            client.set_tag(run.info.run_id, "failure_reason", why[:5000])
            client.set_tag(run.info.run_id, "pmoloc.repaired", "true")
            client.set_terminated(run.info.run_id, status="FAILED")
        except Exception as exc:  # the store refuses again: left for the next start
            if not quiet:
                warn(f"run {run.info.run_id} not repaired: {one_line(exc)}")
            continue
        repaired += 1
        if not quiet:
            print(f"run {run.info.run_id} FAILED: {why}")
    return repaired


def main(argv: list[str] | None = None) -> int:
    """``python -m pmoloc.store repair [--tracking-uri URI]``: end the runs left RUNNING."""
    parser = argparse.ArgumentParser(
        prog="python -m pmoloc.store", description=__doc__.split("\n\n")[0]
    )
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser("repair", help="end the runs a dead process or store left RUNNING")
    rep.add_argument(
        "--tracking-uri",
        default=None,
        help="the store (default: $MLFLOW_TRACKING_URI or the project's mlflow.db)",
    )
    args = parser.parse_args(argv)

    uri = args.tracking_uri or default_tracking_uri()
    try:
        check_store_uri(uri)
        path = sqlite_path(uri)
        if path is not None and not path.is_file():
            raise StoreError(uri, "no such database file")
        import mlflow

        n = repair_runs(mlflow.MlflowClient(tracking_uri=uri))
    except Exception as exc:
        print(
            f"error: {one_line(exc)}" if not isinstance(exc, StoreError) else one_line(exc),
            file=sys.stderr,
        )
        return 1
    print(f"{n} run(s) repaired in {uri}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
