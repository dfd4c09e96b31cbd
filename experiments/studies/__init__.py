"""Mechanism studies: under which conditions does a claim of the paper hold?

Each claim that does not reproduce in ``reports/`` (Fig. 3a, 3b, 3c, 9c, 9d, 9e) gets a
:class:`Study`: the claim's test, repeated over a grid of conditions (two swept axes, e.g.
initial data × predictive variance) that plausibly decide it. A study is run by the figures'
machinery (:meth:`Study.figure` is a :class:`~experiments.figures.Figure` whose runs are
conditions × arms and whose claim function judges every condition), and ends in one sentence
generated from the conditions' deciding tests (:func:`finding`), Holm-adjusted over the
study's conditions, so "the claim holds under some condition" keeps a family-wise error rate
of 5 % however many conditions were tried.

The conditions were chosen after seeing the figures' failures, so a study's finding is
exploratory until it replicates on seeds it has not seen: the conditions that survive Holm
are run again at fresh seeds from 1000 (:class:`Confirmation`). A study with no surviving
condition confirms nothing and runs no second stage.

The modules: :mod:`~experiments.studies.study` (:class:`Study`),
:mod:`~experiments.studies.finding` (:func:`finding`), :mod:`~experiments.studies.confirmation`
(the held-out stage), the studies of the paper's claims (:mod:`~experiments.studies.paper`) and
beyond it (:mod:`~experiments.studies.beyond`), and the table (:mod:`~experiments.studies.table`).
docs/figures.md says what each study asks, docs/verdicts.md how it is decided.
"""

from experiments.studies.beyond import (
    BASE_ELITES,
    BASE_SAMPLES,
    BEYOND_STUDIES,
    ERROR_KEYS,
    FITC,
    HISTORIES,
    HORIZONS,
    MPC,
    PLANTS,
    SCALED_HORIZONS,
    TRACKS,
    ms_per_decision,
)
from experiments.studies.confirmation import CONFIRM_START, MIN_SEEDS, Confirmation
from experiments.studies.finding import CELL_WORDS, Finding, finding
from experiments.studies.paper import (
    GRID,
    LATENT,
    LOW,
    PAPER_STUDIES,
    RANDOM,
    SIGMAS,
    SURROGATE_RANDOM_INIT,
    TOTAL,
    mean_error_diff,
)
from experiments.studies.study import SEP, Budget, Level, Result, SecondClaim, Study
from experiments.studies.table import ENTRIES, STUDIES, STUDY_LIST

__all__ = [
    "BASE_ELITES",
    "BASE_SAMPLES",
    "BEYOND_STUDIES",
    "CELL_WORDS",
    "CONFIRM_START",
    "ENTRIES",
    "ERROR_KEYS",
    "FITC",
    "GRID",
    "HISTORIES",
    "HORIZONS",
    "LATENT",
    "LOW",
    "MIN_SEEDS",
    "MPC",
    "PAPER_STUDIES",
    "PLANTS",
    "RANDOM",
    "SCALED_HORIZONS",
    "SEP",
    "SIGMAS",
    "STUDIES",
    "STUDY_LIST",
    "SURROGATE_RANDOM_INIT",
    "TOTAL",
    "TRACKS",
    "Budget",
    "Confirmation",
    "Finding",
    "Level",
    "Result",
    "SecondClaim",
    "Study",
    "finding",
    "mean_error_diff",
    "ms_per_decision",
]
