"""``python -m pmoloc.analysis.aggregate``: the same command as ``python -m pmoloc.aggregate``."""

import sys

from pmoloc.analysis.aggregate.command import main

sys.exit(main())
