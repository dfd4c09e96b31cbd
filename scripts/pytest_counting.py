"""A pytest plugin for ``scripts/bench_tests.py``: what a test run starts, written to JSON.

Loaded with ``-p pytest_counting`` (this directory on ``PYTHONPATH``), it records every Python
process the test process starts (``subprocess.Popen`` of an interpreter or of a console script
of this environment, and every ``multiprocessing`` process) with the test that started it, and
at the end counts the MLflow SQLite stores under the test run's temporary directory by their
Default experiment's creation time: a store MLflow initialised has its own, a copy of an
initialised store has its template's. It changes nothing the tests see, so it measures any
checkout of the project alike. Output: ``$PYTEST_COUNTING_OUT`` (default
``pytest-counting.json``).
"""

from __future__ import annotations

import json
import multiprocessing.process
import os
import sqlite3
import sys
from pathlib import Path

import pytest

_MAIN = os.getpid()
_current = ["<collection>"]
_events: list[tuple[str, str]] = []  # (test node id, what started)


def _is_python(executable: object, args: object) -> bool:
    argv = [str(a) for a in args] if isinstance(args, list | tuple) else [str(args)]
    program = str(executable) if executable else (argv[0] if argv else "")
    name = os.path.basename(program)
    return (
        program in (sys.executable, os.path.realpath(sys.executable))
        or name.startswith("python")
        or os.path.dirname(program) == os.path.dirname(sys.executable)
    )


def _audit(event: str, args: tuple) -> None:
    if event == "subprocess.Popen" and os.getpid() == _MAIN and _is_python(args[0], args[1]):
        argv = args[1]
        text = " ".join(map(str, argv)) if isinstance(argv, list | tuple) else str(argv)
        _events.append((_current[0], text[:200]))


sys.addaudithook(_audit)
_start = multiprocessing.process.BaseProcess.start


def _counted_start(self: multiprocessing.process.BaseProcess) -> None:
    if os.getpid() == _MAIN:
        _events.append((_current[0], f"multiprocessing {type(self).__name__}"))
    _start(self)


multiprocessing.process.BaseProcess.start = _counted_start  # type: ignore[method-assign]


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    _current[0] = item.nodeid
    yield


def mlflow_stores(root: Path) -> tuple[int, int]:
    """(MLflow SQLite stores under ``root``, distinct initialisations among them)."""
    files, inits = 0, set()
    for db in root.rglob("*.db"):
        try:
            con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
            try:
                row = con.execute(
                    "SELECT creation_time FROM experiments WHERE experiment_id = 0"
                ).fetchone()
            finally:
                con.close()
        except sqlite3.Error:  # not an MLflow store (optuna's, a corrupted one on purpose)
            continue
        files += 1
        inits.add(row[0] if row else str(db))
    return files, len(inits)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if os.getpid() != _MAIN or hasattr(session.config, "workerinput"):  # an xdist worker
        return
    basetemp = session.config._tmp_path_factory.getbasetemp()  # noqa: SLF001
    files, inits = mlflow_stores(Path(basetemp))
    per_test: dict[str, int] = {}
    for node, _ in _events:
        per_test[node] = per_test.get(node, 0) + 1
    out = Path(os.environ.get("PYTEST_COUNTING_OUT", "pytest-counting.json"))
    out.write_text(
        json.dumps(
            {
                "python_processes": len(_events),
                "mlflow_store_files": files,
                "mlflow_stores_initialised": inits,
                "processes_per_test": dict(sorted(per_test.items(), key=lambda kv: -kv[1])),
                "processes": _events,
            },
            indent=1,
        )
    )
