"""Output paths: names made safe to be path parts, directories claimed by one run at a time,
files replaced whole.

* :func:`safe_name`: a config value (``controller.name``) as one path component, so that
  ``controller.name=../../x`` cannot place a run's files outside ``outputs/``;
* :class:`DirClaim`: an exclusive ``flock`` on ``<dir>/.pmoloc.lock`` held while a run writes
  there -- a second run in the same directory is refused, not merged; the lock dies with its
  process, so a killed run leaves no stale claim, and "is this run still alive?" can be asked
  of its directory (:mod:`pmoloc.tracking.store`'s repair does);
* :func:`write_text_atomic`: a temporary file renamed over the target (a full disk leaves the
  old file or none, never a 0-byte or half one).
"""

from __future__ import annotations

import contextlib
import os
import re
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX: no claims
    fcntl = None  # type: ignore[assignment]

LOCK_NAME = ".pmoloc.lock"  #: the claim file of a directory a run writes to
_UNSAFE = re.compile(r"[^A-Za-z0-9._+=,@-]+")


def safe_name(value: object, max_len: int = 100) -> str:
    """``value`` as one path component: every run of characters other than letters, digits
    and ``._+=,@-`` (a ``/``, a space, a NUL), and every run of two or more dots, becomes
    ``_``; leading dots and underscores are dropped (no hidden file); at most ``max_len``
    characters; never empty: ``../../w/x`` -> ``w_x``."""
    text = re.sub(r"\.{2,}", "_", _UNSAFE.sub("_", str(value)))  # no "..", no "/"
    text = re.sub(r"_+", "_", text).lstrip("._")[:max_len]
    return text or "_"


class DirClaim:
    """An exclusive, non-blocking claim of ``directory`` by this process (see the module
    docstring). :meth:`release` (or the process's end) gives it up.

    Raises:
        BlockingIOError: another process (or another claim of this one) holds it; the
            message names the directory and the holder's pid.
    """

    def __init__(self, directory: str | Path) -> None:
        self.path = Path(directory) / LOCK_NAME
        self._file = None
        if fcntl is None:
            return
        f = open(self.path, "a+")  # noqa: SIM115  (kept open: the claim lasts as long)
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "?"
            f.close()
            raise BlockingIOError(
                f"{directory} is in use by another run (pid {holder}): choose another "
                "directory (hydra.run.dir / hydra.sweep.dir)"
            ) from None
        except OSError:
            f.close()
            raise
        with contextlib.suppress(OSError):
            f.seek(0)
            f.truncate()
            f.write(str(os.getpid()))
            f.flush()
        self._file = f

    def release(self) -> None:
        """Give the claim up (idempotent)."""
        if self._file is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._file, fcntl.LOCK_UN)
            self._file.close()
            self._file = None


def is_claimed(directory: str | Path) -> bool:
    """Does a live process hold ``directory``'s claim? (``False`` without a claim file, or
    where it cannot be asked.)"""
    path = Path(directory) / LOCK_NAME
    if fcntl is None or not path.is_file():
        return False
    try:
        with open(path) as f:
            try:
                fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f, fcntl.LOCK_UN)
    except OSError:
        return False
    return False


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` through ``<path>.partial`` and a rename: ``path`` is either
    the whole new text or what it was before.

    Raises:
        OSError: it could not be written (the partial file is removed).
    """
    partial = f"{path}.partial"
    try:
        with open(partial, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(partial, path)
    except OSError:
        with contextlib.suppress(OSError):
            os.remove(partial)
        raise
