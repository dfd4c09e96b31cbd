"""``python -m pmoloc.tune``: the command of :mod:`pmoloc.integrations.tune_results`. This
module's names moved to :mod:`pmoloc.integrations.tune` (the study, its storage, the pruner)
and :mod:`pmoloc.integrations.tune_results` (the results, the command line); they forward, with
a ``DeprecationWarning``, for one release."""

import sys

from pmoloc._moved import forward

_RESULTS = frozenset(
    {
        "TUNING_KEYS",
        "trials_table",
        "finished_trials",
        "BOUND_MARGIN",
        "best_on_bound",
        "tuning_block",
        "log_study",
        "main",
    }
)
__getattr__ = forward(
    __name__,
    "pmoloc.integrations.tune",
    moved=dict.fromkeys(_RESULTS, "pmoloc.integrations.tune_results"),
)


if __name__ == "__main__":
    from pmoloc.integrations.tune_results import main

    sys.exit(main())
