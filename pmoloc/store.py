"""``python -m pmoloc.store``: the command of :mod:`pmoloc.tracking.store`, which this module's
names moved to
(they forward, with a ``DeprecationWarning``, for one release)."""

import sys

from pmoloc._moved import forward

__getattr__ = forward(__name__, "pmoloc.tracking.store")


if __name__ == "__main__":
    from pmoloc.tracking.store import main

    sys.exit(main())
