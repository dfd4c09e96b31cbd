"""The project's error hierarchy: every message says what was expected and what was found."""

from __future__ import annotations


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
