"""Moved to :mod:`pmoloc.analysis.stats`; its names forward from here, with a
``DeprecationWarning``,
for one release."""

from pmoloc._moved import forward

__getattr__ = forward(__name__, "pmoloc.analysis.stats")
