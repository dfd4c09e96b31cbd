"""What produced a result: the code's git identity, the command line, the user.

Every MLflow run carries it as tags (:func:`run_tags`, MLflow's standard ``mlflow.source.*``
and ``mlflow.user`` plus ``pmoloc.version``, ``pmoloc.torch_threads``, ``git_dirty`` and
``command``), and every committed report states the git tree ids of the directories its
numbers depend on (:func:`tree_ids`), for the record. Whether a report is still fresh is
decided finer, by what its runs depend on (:mod:`pmoloc.tracking.runcache`, ``python -m experiments
check-reports``).

Outside a git checkout (an installed package) the git fields are ``"unknown"``.
"""

from __future__ import annotations

import functools
import getpass
import os
import shlex
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from pmoloc import __version__

PROJECT_ROOT = Path(__file__).resolve().parents[2]
#: the directories whose content decides a report's numbers (tests, docs and reports do not)
CODE_DIRS = ("pmoloc", "experiments", "conf", "data")
UNKNOWN = "unknown"


def _git(*args: str, root: Path = PROJECT_ROOT, strip: bool = True) -> str | None:
    """The stdout of ``git args`` in ``root`` (stripped), or ``None`` if git fails."""
    try:
        out = subprocess.run(
            ["git", *args], cwd=root, capture_output=True, text=True, timeout=20, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if strip else out.stdout


def git_commit(root: Path = PROJECT_ROOT) -> str:
    """``HEAD``'s commit id, or ``"unknown"``."""
    return _git("rev-parse", "HEAD", root=root) or UNKNOWN


def dirty_paths(paths: Sequence[str] = (), root: Path = PROJECT_ROOT) -> list[str] | None:
    """Files with uncommitted changes (tracked or untracked, not ignored) under ``paths``
    (everything if empty); ``None`` outside a git checkout."""
    out = _git("status", "--porcelain", "--", *paths, root=root, strip=False)
    if out is None:
        return None
    return [line[3:] for line in out.splitlines() if line.strip()]


def tree_ids(dirs: Sequence[str] = CODE_DIRS, rev: str = "HEAD", root: Path = PROJECT_ROOT):
    """``{dir: git tree id at rev}`` (``git rev-parse rev:dir``), ``"unknown"`` where missing."""
    return {d: _git("rev-parse", f"{rev}:{d}", root=root) or UNKNOWN for d in dirs}


COMMAND_ENV = "PMOLOC_COMMAND"


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command as a shell would re-run it: ``python run.py actuator=B ...``.

    In a worker process (a joblib job, a figure's process pool) ``sys.argv`` is the worker's;
    the launching process exports its own command first (:func:`export_command`).
    """
    if argv is None and os.environ.get(COMMAND_ENV):
        return os.environ[COMMAND_ENV]
    argv = list(sys.argv if argv is None else argv)
    if argv and argv[0].endswith("__main__.py"):  # python -m package
        argv[0] = f"-m {Path(argv[0]).parent.name}"
        return "python " + argv[0] + "".join(" " + shlex.quote(a) for a in argv[1:])
    return "python " + shlex.join(argv)


def export_command(command: str | None = None) -> None:
    """Make ``command`` (default: this process's) the command of worker processes started
    from now on (they inherit the environment)."""
    os.environ[COMMAND_ENV] = command or command_line()


@functools.lru_cache(maxsize=1)
def _identity() -> tuple[str, str]:
    dirty = dirty_paths()
    return git_commit(), UNKNOWN if dirty is None else str(bool(dirty)).lower()


def run_tags(source_name: str | None = None) -> dict[str, str]:
    """MLflow tags naming the code and command that made a run (computed once per process)."""
    commit, dirty = _identity()
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = os.environ.get("USER", UNKNOWN)
    return {
        "mlflow.source.git.commit": commit,
        "mlflow.source.name": source_name or (Path(sys.argv[0]).name if sys.argv else UNKNOWN),
        "mlflow.source.type": "LOCAL",
        "mlflow.user": user,
        "pmoloc.version": __version__,
        # the run's torch/BLAS threads (pmoloc.numerics): they decide the GP's rounding
        "pmoloc.torch_threads": os.environ.get("PMOLOC_TORCH_THREADS", "1"),
        "git_dirty": dirty,
        "command": command_line()[:5000],
    }
