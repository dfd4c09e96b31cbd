"""The project's error hierarchy: every message says what was expected and what was found."""

from __future__ import annotations

import re
import sys


class PmolocError(Exception):
    """Base class of every error raised on purpose by this package."""


class ConfigError(PmolocError, ValueError):
    """A configuration value is invalid. The message names the key."""

    def __init__(self, key: str, message: str) -> None:
        self.key, self.message = key, message
        super().__init__(f"config error: {key}: {message}")


class PlantFault(PmolocError, RuntimeError):
    """A plant (simulator, rig, emulator) failed or returned an invalid reading."""


class ModelError(PmolocError, RuntimeError):
    """The dynamics model could not be fitted or evaluated."""


class StoreError(PmolocError, RuntimeError):
    """The MLflow store cannot be used: a bad tracking URI, a read-only, corrupt or locked
    database. Raised before the closed loop starts; the message (one line) names the URI."""

    def __init__(self, uri: str, message: str) -> None:
        self.uri, self.message = uri, message
        super().__init__(f"MLflow store {uri}: {message}")


class OutputError(PmolocError, OSError):
    """The run's output directory (or a file in it) cannot be written. Raised before the
    closed loop starts; the message (one line) names the path."""

    def __init__(self, path: object, message: str) -> None:
        self.path, self.message = str(path), message
        super().__init__(f"output {path}: {message}")


def warn(message: str) -> None:
    """One line on stderr for a problem that does not end the run (``warning: ...``)."""
    print(f"warning: {message}", file=sys.stderr, flush=True)


def one_line(exc: BaseException) -> str:
    """An exception as one line: this package's errors by their message (it names the key,
    the value, the port), others as ``"Type: first line"`` -- the first line that says what
    happened (SQLAlchemy's and MLflow's messages go on with notes, the statement, links)."""
    lines = [line.strip() for line in str(exc).splitlines()]
    lines = [line for line in lines if line and not line.startswith("(raised as a result of")]
    first = lines[0] if lines else ""
    schemes = re.search(r"unsupported URI .*Supported URI schemes are: (\[[^]]*\])", first)
    if schemes:  # MLflow's store registry, whose message says "model registry"
        return f"unsupported URI scheme (MLflow knows {schemes.group(1)})"
    return (first if isinstance(exc, PmolocError) else f"{type(exc).__name__}: {first}")[:500]
