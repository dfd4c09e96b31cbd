"""The paper's figures as sets of runs over seeds, and their claims as statistical tests.

Each :class:`Figure` names its runs, how many seeds its report uses, the paper's numbers, how
to draw it, and its claim: a function of the runs' summaries over seeds that returns a
:class:`Claim` decided by its deciding tests (:class:`Primary`: an
:class:`~pmoloc.analysis.verdicts.Evidence` with its SESOI and why, decided per metric by
:data:`DECIDERS`). :mod:`experiments.runner` executes them.

Every run of a figure is repeated for seeds ``0..K-1`` (the one ``seed`` of the config feeds
the reference, the plant's noise and unit draw, the initial data and random candidates), and
both sides of a comparison use the same seeds: tests are paired by seed.

The modules: :mod:`~experiments.figures.types` (the types), :mod:`~experiments.figures.rows`
(reading the runs' rows), :mod:`~experiments.figures.deciding` (SESOI, deciders, the tests'
builders), :mod:`~experiments.figures.protocol` (the paper's protocol and words), the claims
(:mod:`~experiments.figures.steps`, :mod:`~experiments.figures.learning`,
:mod:`~experiments.figures.comparisons`) and the table (:mod:`~experiments.figures.table`).
docs/figures.md and docs/verdicts.md say what each figure tests and how it is decided.
"""

from experiments.figures.deciding import (
    DECIDERS,
    SESOI,
    below_sesoi_primary,
    beside_trend,
    iterations_primary,
    magnitude,
    primary,
    slope_primary,
)
from experiments.figures.learning import learning_change, learning_effect
from experiments.figures.protocol import (
    FIG3A_NOISE_FREE,
    FIG9E,
    FIG9E_STEPS,
    FIG9E_TARGETS,
    FIXED_NOTE,
    FIXED_PASS,
    FIXED_STEPS,
    NO_LEARNING,
    PAPER,
    PAPER_SAYS,
)
from experiments.figures.rows import event_times, iteration_values, per_seed, run_mean, slug, values
from experiments.figures.steps import TOLERANCE, at_converged_step, converged_step, step_settling
from experiments.figures.table import (
    FIGURES,
    FROZEN,
    PILCO_FAST,
    PILCO_J,
    SIM_A,
    SURROGATE_A,
    steps_reference,
)
from experiments.figures.types import Claim, Figure, Primary, Row, Rows, Test

__all__ = [
    "DECIDERS",
    "FIG3A_NOISE_FREE",
    "FIG9E",
    "FIG9E_STEPS",
    "FIG9E_TARGETS",
    "FIGURES",
    "FIXED_NOTE",
    "FIXED_PASS",
    "FIXED_STEPS",
    "FROZEN",
    "NO_LEARNING",
    "PAPER",
    "PAPER_SAYS",
    "PILCO_FAST",
    "PILCO_J",
    "SESOI",
    "SIM_A",
    "SURROGATE_A",
    "TOLERANCE",
    "Claim",
    "Figure",
    "Primary",
    "Row",
    "Rows",
    "Test",
    "at_converged_step",
    "below_sesoi_primary",
    "beside_trend",
    "converged_step",
    "event_times",
    "iteration_values",
    "iterations_primary",
    "learning_change",
    "learning_effect",
    "magnitude",
    "per_seed",
    "primary",
    "run_mean",
    "slope_primary",
    "slug",
    "step_settling",
    "steps_reference",
    "values",
]
