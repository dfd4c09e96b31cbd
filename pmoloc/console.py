"""A console that can go away: a closed stdout or stderr does not end a run.

``python run.py ... | head`` closes the pipe after ten lines; an SSH session that drops takes the
terminal with it (``EIO``), and a ``nohup`` run's terminal may be gone too. A run on a rig must
go on (or end) as it would have, with every sample in its files: :func:`guard` replaces
``sys.stdout`` and ``sys.stderr`` by streams whose failed writes are dropped. The first failure
points the file descriptor at ``/dev/null`` (so the interpreter's own flush at exit finds nothing
to complain about) and, for stdout, says so once on stderr.
"""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Any, TextIO


class GuardedStream:
    """``stream``, but a write or flush that fails (``OSError``: ``EPIPE``, ``EIO``; a closed
    file's ``ValueError``) drops the output instead of raising.

    Attributes:
        lost: why the console went away (``""`` while it works).
    """

    def __init__(self, stream: TextIO, name: str) -> None:
        self.stream, self.name, self.lost = stream, name, ""

    def write(self, text: str) -> int:
        if not self.lost:
            try:
                self.stream.write(text)
            except (OSError, ValueError) as exc:
                self._lose(exc)
        return len(text)

    def flush(self) -> None:
        if not self.lost:
            try:
                self.stream.flush()
            except (OSError, ValueError) as exc:
                self._lose(exc)

    def _lose(self, exc: BaseException) -> None:
        self.lost = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
        with contextlib.suppress(OSError, ValueError, AttributeError):
            fd = self.stream.fileno()
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, fd)  # the buffered rest, and everything later, goes nowhere
            os.close(null)
        if self.name == "stdout":
            with contextlib.suppress(Exception):
                sys.stderr.write(
                    f"warning: stdout is closed ({self.lost}): console output dropped; the run "
                    "goes on, its outputs are written to files\n"
                )
                sys.stderr.flush()

    def __getattr__(self, name: str) -> Any:  # fileno, isatty, encoding, ...
        if name.startswith("__") or name == "stream":
            raise AttributeError(name)
        return getattr(self.stream, name)


def guard() -> None:
    """Guard ``sys.stdout`` and ``sys.stderr`` (idempotent)."""
    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        if stream is not None and not isinstance(stream, GuardedStream):
            setattr(sys, name, GuardedStream(stream, name))
