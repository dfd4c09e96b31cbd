"""What a figure is and what its claim returns: :class:`Figure`, :class:`Claim`, its deciding
tests (:class:`Primary`) and the tests reported beside them (:class:`Test`).

A claim's verdict (a word of :data:`pmoloc.analysis.verdicts.WORDS`) comes from its deciding
tests through :func:`pmoloc.analysis.verdicts.decide` (one Holm family) or, for a claim that
needs every part, :func:`pmoloc.analysis.verdicts.decide_all` (docs/verdicts.md).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from pmoloc.analysis import stats, verdicts

if TYPE_CHECKING:
    from experiments.studies import Finding, Study

#: a run's summary.json (metrics of docs/metrics.md, per-iteration rows) + ``step_duration_s``
Row = dict
Rows = dict[str, list[Row]]  #: label -> one row per seed, aligned by seed across labels


@dataclass(frozen=True)
class Test:
    """A test reported beside a claim's deciding ones (never deciding it).

    Attributes:
        name: what it tests, in words ("PMOLOC − PILCO, mean tracking error (°)").
        result: a :class:`~pmoloc.analysis.stats.Comparison`, :class:`~pmoloc.analysis.stats.Trend`,
            :class:`~pmoloc.analysis.stats.Rate` or :class:`~pmoloc.analysis.verdicts.Evidence`.
        primary: always ``False``: a claim is decided by its :class:`Primary` tests.
        timing: a test of wall times (machine-dependent: reported with the compute times).
    """

    name: str
    result: stats.Comparison | stats.Trend | stats.Rate | verdicts.Evidence
    primary: bool = False
    timing: bool = False

    def __post_init__(self) -> None:
        if self.primary:
            raise ValueError(f"a claim is decided by its Primary tests, not by {self.name}")


@dataclass(frozen=True)
class Primary:
    """One deciding test of a claim: its evidence, its SESOI's rationale and the decider.

    Attributes:
        evidence: a :class:`pmoloc.analysis.verdicts.Evidence` (its ``sesoi`` in ``unit``).
        unit: the effect's unit ("°", "points", "s", "iterations").
        rationale: why that SESOI, in one line.
        decider: the metric's robust decider and why
            (:data:`experiments.figures.deciding.DECIDERS`).
    """

    evidence: verdicts.Evidence
    unit: str
    rationale: str
    decider: str


@dataclass(frozen=True)
class Claim:
    """The paper's claim, what was tested, and the verdict.

    Attributes:
        statement: the paper's claim as tested here, in one sentence.
        primary: the deciding tests, one family: Holm over them
            (:func:`pmoloc.analysis.verdicts.decide`) or, for a claim that needs every part
            (``conjunction``), each part at α (:func:`pmoloc.analysis.verdicts.decide_all`).
        tests: tests reported beside (never deciding).
        note: what a reader should know to interpret the verdict (optional).
        paper: the paper's wording of the result the claim tests.
        conjunction: the claim holds only if every primary test holds.
        finding: a study's :class:`experiments.studies.Finding` (its verdict over conditions).
        also: a study's second finding on the same runs (reported, not deciding).
    """

    statement: str
    primary: tuple[Primary, ...] = ()
    tests: tuple[Test, ...] = ()
    note: str = ""
    paper: str = ""
    conjunction: bool = False
    finding: Finding | None = None
    also: Finding | None = None

    @functools.cached_property
    def decision(self) -> verdicts.Decision:
        if self.finding is not None:
            return self.finding.decision
        ev = [p.evidence for p in self.primary]
        return verdicts.decide_all(ev) if self.conjunction else verdicts.decide(ev)

    @property
    def verdict(self) -> str:
        return self.decision.verdict


@dataclass(frozen=True)
class Figure:
    """One figure of the paper.

    Attributes:
        id: the command-line id (``fig3a`` ...).
        title: what it shows.
        runs: ``(label, overrides)`` pairs; every run also gets the figure's ``common``.
        common: overrides shared by the figure's runs.
        seeds: the number of seeds (0..seeds-1) of its committed report.
        seeds_why: why that many (the power analysis it was chosen by), for the report.
        paper: the paper's numbers per label (``{"mean_tracking_error": 3.59, ...}``).
        layout: ``"overlay"`` (one angle axis, runs overlaid) or ``"panels"`` (one per run).
        claim: ``rows -> Claim``, judged on the runs over seeds.
        plot: extra options of :func:`pmoloc.analysis.plots.seeds_figure` (``pressure``,
            ``blocked_above``).
        study: the :class:`experiments.studies.Study` this figure runs (``None`` for the
            paper's figures).
        seed_start: the first seed: the runs are at ``seed_start..seed_start+seeds-1``
            (a study's held-out confirmation starts at 1000).
    """

    id: str
    title: str
    runs: tuple[tuple[str, tuple[str, ...]], ...]
    common: tuple[str, ...] = ()
    seeds: int = 10
    seeds_why: str = ""
    paper: dict[str, dict[str, float]] = field(default_factory=dict)
    layout: str = "overlay"
    claim: Callable[[Rows], Claim] | None = None
    plot: dict[str, Any] = field(default_factory=dict)
    study: Study | None = None
    seed_start: int = 0
