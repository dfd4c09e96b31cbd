"""``python -m pmoloc.aggregate``: the command of :mod:`pmoloc.analysis.aggregate`, which this
module's names moved to
(they forward, with a ``DeprecationWarning``, for one release)."""

import sys

from pmoloc._moved import forward

__getattr__ = forward(__name__, "pmoloc.analysis.aggregate")


if __name__ == "__main__":
    from pmoloc.analysis.aggregate import main

    sys.exit(main())
