"""Facts about the machine a run uses."""

from __future__ import annotations

import os


def usable_cores() -> int:
    """The CPU cores this process may run on: its affinity mask on Linux (a container's or
    ``taskset``'s limit), ``os.cpu_count()`` elsewhere; at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1
