"""``python -m pmoloc.tune``: the command of :mod:`pmoloc.integrations.tune`, which this module's
names moved to
(they forward, with a ``DeprecationWarning``, for one release)."""

import sys

from pmoloc._moved import forward

__getattr__ = forward(__name__, "pmoloc.integrations.tune")


if __name__ == "__main__":
    from pmoloc.integrations.tune import main

    sys.exit(main())
