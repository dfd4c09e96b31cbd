"""Moved to :mod:`pmoloc.integrations.envs`; its names forward from here, with a
``DeprecationWarning``,
for one release."""

import pmoloc.integrations.envs  # noqa: F401, E402  (registers pmoloc/SoftActuator-v0)
from pmoloc._moved import forward

__getattr__ = forward(__name__, "pmoloc.integrations.envs")
