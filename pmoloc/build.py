"""Moved to :mod:`pmoloc.config.build`; its names forward from here, with a
``DeprecationWarning``, for one release."""

from pmoloc._moved import forward
from pmoloc.config.builders import MODULES

__getattr__ = forward(__name__, "pmoloc.config.build", moved=MODULES)
