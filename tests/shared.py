"""What several test modules share: ``python run.py`` as a subprocess and in this process, and
fresh MLflow stores copied from one store initialised per session.

A new SQLite store costs MLflow's whole schema migration (several seconds on a slow disk);
every store a test needs fresh is instead a copy of one that MLflow initialised at the start
of the session (:func:`new_store`), exactly what MLflow would have created. Runs that several
tests only read are session fixtures (``conftest.py``).
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import logging
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import mlflow

ROOT = Path(__file__).resolve().parents[1]

_session_dir: Path | None = None  # set by conftest.py: the session's temporary directory
_template: Path | None = None


def set_session_dir(path: Path) -> None:
    global _session_dir
    _session_dir = path


def store_template() -> Path:
    """The session's initialised, empty MLflow store, created by MLflow on first use."""
    global _template
    if _template is None:
        if _session_dir is None:
            raise RuntimeError("set_session_dir() was not called (tests/conftest.py does)")
        db = _session_dir / "store-template" / "mlflow.db"
        db.parent.mkdir(parents=True, exist_ok=True)
        client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{db}")
        client.search_experiments()  # creates the schema and the Default experiment
        _template = db
    return _template


def new_store(db: Path, cwd: Path | None = None, artifact_root: str | None = None) -> str:
    """A fresh MLflow store at ``db`` (a copy of :func:`store_template`); returns its URI.

    SQLite's backup API copies a consistent image whatever connection the template still has.
    The Default experiment's artifact location is the one MLflow gives a store created from
    ``cwd`` (``<cwd>/mlruns/0``, the process's working directory by default), or
    ``<artifact_root>/0`` (an ``mlflow server``'s default artifact root, ``mlflow-artifacts:``).
    """
    db.parent.mkdir(parents=True, exist_ok=True)
    src = sqlite3.connect(f"file:{store_template()}?mode=ro", uri=True)
    dst = sqlite3.connect(db)
    try:
        src.backup(dst)
        location = (
            f"{artifact_root.rstrip('/')}/0"
            if artifact_root is not None
            else str(Path(cwd or Path.cwd()) / "mlruns" / "0")
        )
        with dst:
            dst.execute(
                "UPDATE experiments SET artifact_location = ? WHERE experiment_id = 0", (location,)
            )
    finally:
        src.close()
        dst.close()
    return f"sqlite:///{db}"


# ---------------------------------------------------------------- python run.py, a subprocess
@dataclass
class Cli:
    """One finished ``run.py`` (a subprocess or :func:`run_in_process`) and where it wrote."""

    proc: subprocess.CompletedProcess[str]
    tmp: Path
    db: Path
    out: Path

    @property
    def uri(self) -> str:
        return f"sqlite:///{self.db}"

    def client(self) -> mlflow.MlflowClient:
        return mlflow.MlflowClient(tracking_uri=self.uri)

    def runs(self) -> list:
        client = self.client()
        ids = [e.experiment_id for e in client.search_experiments()]
        return client.search_runs(ids) if ids else []


def copy_project(dst: Path) -> Path:
    """The project's files (tracked and untracked, not ignored; no ``reports/``) in ``dst``.

    Raises:
        OSError, subprocess.SubprocessError: git cannot list the files.
    """
    listed = (
        subprocess.run(
            ["git", "ls-files", "-co", "--exclude-standard", "-z"],
            cwd=ROOT,
            capture_output=True,
            check=True,
            timeout=60,
        )
        .stdout.decode()
        .split("\0")
    )
    for name in filter(None, listed):
        src = ROOT / name
        if name.startswith("reports/") or not src.is_file():
            continue
        (dst / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst / name)
    return dst


def clean_env() -> dict[str, str]:
    """This environment without a tracking URI or Hydra's full tracebacks."""
    drop = ("MLFLOW_TRACKING_URI", "HYDRA_FULL_ERROR")
    return {k: v for k, v in os.environ.items() if k not in drop}


def run_cli(tmp: Path, *args: str, out_key: str = "hydra.run.dir", store: bool = True) -> Cli:
    """``python run.py *args`` logging to ``<tmp>/mlflow.db`` (a fresh store, or none yet when
    ``store`` is false) with its Hydra output in ``<tmp>/out``."""
    db, out = tmp / "mlflow.db", tmp / "out"
    if store:
        new_store(db, cwd=ROOT)
    proc = subprocess.run(
        [
            sys.executable,
            "run.py",
            *args,
            f"mlflow.tracking_uri=sqlite:///{db}",
            f"{out_key}={out}",
        ],
        cwd=ROOT,
        env=clean_env(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    return Cli(proc, tmp, db, out)


def describe(cli: Cli) -> str:
    return (
        f"exit {cli.proc.returncode}\n--- stdout\n{cli.proc.stdout}\n--- stderr\n{cli.proc.stderr}"
    )


# ---------------------------------------------------------------- python run.py, in this process
_run_py: ModuleType | None = None


def run_py_module() -> ModuleType:
    """``run.py`` imported once (as ``pmoloc_run_py``: it is a script, not a package module)."""
    global _run_py
    if _run_py is None:
        spec = importlib.util.spec_from_file_location("pmoloc_run_py", ROOT / "run.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        # Hydra finds conf/ beside the script of a task function defined in ``__main__``, and
        # as a package of the function's module otherwise: run.py's main is the script's
        module.main.__wrapped__.__module__ = "__main__"
        _run_py = module
    return _run_py


@contextlib.contextmanager
def restored_process_state() -> Iterator[None]:
    """Undo what a run's start changes in the process: signal handlers, logging handlers and
    levels (Hydra's job logging), Hydra's current config."""
    from hydra.core.hydra_config import HydraConfig

    from pmoloc.signals import TERMINATING

    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, *TERMINATING)}
    names = list(logging.root.manager.loggerDict)
    loggers = [logging.getLogger(), *(logging.getLogger(n) for n in names)]
    saved = [(lg, lg.handlers[:], lg.level, lg.propagate, lg.disabled) for lg in loggers]
    try:
        yield
    finally:
        for lg, hs, level, propagate, disabled in saved:
            for h in lg.handlers:
                if h not in hs:
                    h.close()
            lg.handlers[:] = hs
            lg.setLevel(level)
            lg.propagate, lg.disabled = propagate, disabled
        for signum, handler in handlers.items():
            if handler is not None:
                with contextlib.suppress(ValueError, OSError):
                    signal.signal(signum, handler)
        HydraConfig.instance().cfg = None  # type: ignore[assignment]


def run_status(*argv: str) -> subprocess.CompletedProcess[str]:
    """``python run.py *argv`` (exactly these arguments, from this process's working
    directory) by ``run.py``'s own :func:`status` in this process: its exit status and its two
    streams, without an interpreter's start."""
    module = run_py_module()
    stdout, stderr = io.StringIO(), io.StringIO()
    drop = ("MLFLOW_TRACKING_URI", "HYDRA_FULL_ERROR")  # as clean_env() for a subprocess
    env = {k: os.environ.pop(k) for k in drop if k in os.environ}
    try:
        with (
            restored_process_state(),
            contextlib.redirect_stdout(stdout),
            contextlib.redirect_stderr(stderr),
        ):
            code = module.status(list(argv))
    finally:
        os.environ.update(env)
    return subprocess.CompletedProcess(
        ["run.py", *argv], code, stdout.getvalue(), stderr.getvalue()
    )


def run_in_process(tmp: Path, *args: str, out_key: str = "hydra.run.dir") -> Cli:
    """``python run.py *args`` as :func:`run_cli` gives it (no store beforehand), in this
    process (:func:`run_status`). For what happens before a run starts (a refused value);
    what a process boundary does (signals, exit, launchers) needs :func:`run_cli`."""
    db, out = tmp / "mlflow.db", tmp / "out"
    done = run_status(*args, f"mlflow.tracking_uri=sqlite:///{db}", f"{out_key}={out}")
    return Cli(done, tmp, db, out)
