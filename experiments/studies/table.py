"""The studies (:data:`STUDIES`) and every entry of ``python -m experiments``
(:data:`ENTRIES`: the figures, then the studies, each as a figure the runner executes)."""

from __future__ import annotations

from experiments.figures.table import FIGURES
from experiments.figures.types import Figure
from experiments.studies.beyond import BEYOND_STUDIES
from experiments.studies.paper import PAPER_STUDIES
from experiments.studies.study import Study

STUDY_LIST = [*PAPER_STUDIES, *BEYOND_STUDIES]
STUDIES: dict[str, Study] = {s.id: s for s in STUDY_LIST}
#: every entry of ``python -m experiments``: the figures, then the studies
ENTRIES: dict[str, Figure] = {**FIGURES, **{s.id: s.figure() for s in STUDY_LIST}}
