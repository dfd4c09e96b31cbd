"""Moved to :mod:`pmoloc.integrations.hydra_callbacks`; its names forward from here, with a
``DeprecationWarning``,
for one release."""

from pmoloc._moved import forward

__getattr__ = forward(__name__, "pmoloc.integrations.hydra_callbacks")
