"""Process-wide numerics: how many threads torch and the BLAS behind numpy/scipy use.

Importing a ``pmoloc`` module changes nothing process-wide. The GP code is float64 by its own
tensors (whatever torch's default dtype), and the thread counts are set by one explicit call,
:func:`configure`, that the run entry (:func:`pmoloc.runner.run_experiment`) makes.

One thread is the default (``PMOLOC_TORCH_THREADS`` overrides): the matrices of a run are small
(N up to a few thousand), and with one spinning worker per core a second busy process (a
parallel sweep job, another user) makes the workers fight for the cores and slows a run by far
more than a second thread would gain on an idle machine.
"""

from __future__ import annotations

import numbers
import os

from pmoloc.errors import ConfigError

THREADS_ENV = "PMOLOC_TORCH_THREADS"


def default_threads() -> int:
    """The run's thread count: ``$PMOLOC_TORCH_THREADS``, else 1.

    Raises:
        ConfigError: the variable is set to something other than an integer >= 1.
    """
    raw = os.environ.get(THREADS_ENV, "1").strip()
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if n < 1:
        raise ConfigError(THREADS_ENV, f"expected an integer >= 1, got {raw!r}")
    return n


def use_threads(n: int = 1) -> int:
    """Run torch's intra-op work and the BLAS behind numpy on ``n`` threads, process-wide.

    Returns:
        torch's previous thread count (0 without torch installed: only the BLAS is limited).

    Raises:
        ConfigError: ``n`` is not an integer >= 1.
    """
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise ConfigError("threads", f"expected an integer >= 1, got {n!r}")
    from threadpoolctl import threadpool_limits

    threadpool_limits(int(n), user_api="blas")  # not as a context: for the rest of the process
    try:
        import torch
    except ImportError:
        return 0
    before = torch.get_num_threads()
    torch.set_num_threads(int(n))
    return before


def configure() -> int:
    """Set the process's thread counts for runs (:func:`default_threads`); returns the count."""
    n = default_threads()
    use_threads(n)
    return n
