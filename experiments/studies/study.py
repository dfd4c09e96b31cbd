"""A claim's test over a grid of conditions: :class:`Study` (two swept axes, the arms
compared within a condition, the deciding test per condition), run as a
:class:`~experiments.figures.types.Figure` whose runs are conditions × arms; its second claim
on the same runs (:class:`SecondClaim`) and its budget-scaled arms (:class:`Budget`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from experiments.figures.rows import values
from experiments.figures.types import Claim, Figure, Primary, Rows, Test
from experiments.studies.confirmation import CONFIRM_START, MIN_SEEDS, Confirmation
from experiments.studies.finding import Finding, finding
from pmoloc.analysis import stats, verdicts

Level = tuple[str, tuple[str, ...]]  #: a value of a swept axis: (label, Hydra overrides)
Result = stats.Comparison | stats.Trend | stats.Rate | verdicts.Evidence  #: reported beside
SEP = " · "  #: joins row, column and arm in a run's label


@dataclass(frozen=True)
class SecondClaim:
    """A second claim a study judges on the same runs: reported beside the first (never
    deciding the study), its own finding the report's second sentence (``Claim.note``).

    Attributes:
        claim: the claim as a clause.
        test_name: what ``test`` estimates, with its claimed side and units.
        unit: the estimate's unit.
        test: the claim's deciding test per condition, as :attr:`Study.test`.
    """

    claim: str
    test_name: str
    unit: str
    test: Callable[[Rows], Primary]


@dataclass(frozen=True)
class Budget:
    """Arms of a swept parameter whose search budget scales with it, on some conditions.

    Attributes:
        rows: the row labels whose conditions also run these arms (every column).
        arms: the arms ``(label, overrides)``; their labels read ``name=value, ...`` so that
            the trend test finds the parameter.
        fixed: per arm, the fixed-budget arm of the grid it is compared with.
        base_arm: the grid's arm both trends start from (the smallest parameter value).
        claim, test_name: the claim with the scaled budget, as :attr:`Study.claim`.
        test: ``rows -> Primary`` over ``base_arm`` and ``arms``.
        what: the budget rule and its cost, for the report.
    """

    rows: tuple[str, ...]
    arms: tuple[Level, ...]
    fixed: tuple[str, ...]
    base_arm: str
    claim: str
    test_name: str
    test: Callable[[Rows], Primary]
    what: str


@dataclass(frozen=True)
class Study:
    """A claim's test over a grid of conditions.

    Attributes:
        id: the command-line id (``study-cost`` ...).
        title: what it studies.
        claim: the paper's claim as a clause (it goes into the finding's sentence).
        figures: the figure(s) whose claim it explains.
        question: why these conditions, in a few sentences (the report's first paragraph).
        rows, cols: the two swept axes, ``(label, overrides)`` each; a condition is one of
            each.
        row_name, col_name: the axes' names.
        arms: the runs compared within a condition (``(label, overrides)``).
        test: ``(rows of one condition, arm label -> seeds) -> Primary``: the claim's
            deciding test per condition, with its SESOI.
        test_name: what ``test`` estimates, with its claimed side and units.
        unit: the estimate's unit.
        favourable: the estimate's claimed sign (``less`` / ``greater``), for the heatmap.
        extra: more tests per condition (``name, result``), reported, never deciding.
        common: overrides shared by every run.
        seeds: seeds of the committed report (the exploratory stage: ``0..seeds-1``).
        also: a second claim judged on the same runs (:class:`SecondClaim`).
        confirm_seeds: seeds of the held-out confirmation (``CONFIRM_START`` on).
        budget: arms whose search budget scales with a swept parameter (:class:`Budget`),
            run on some conditions and judged beside.
        cost_note: why the study runs below :data:`MIN_SEEDS` seeds, if it does (its runs'
            compute), said in its report beside the seeds the power analysis asks for.
    """

    id: str
    title: str
    claim: str
    figures: str
    question: str
    rows: tuple[Level, ...]
    cols: tuple[Level, ...]
    row_name: str
    col_name: str
    arms: tuple[Level, ...]
    test: Callable[[Rows], Primary]
    test_name: str
    unit: str = ""
    favourable: str = "less"
    extra: Callable[[Rows], list[tuple[str, Result]]] = lambda rows: []
    common: tuple[str, ...] = ()
    seeds: int = 5
    also: SecondClaim | None = None
    beyond: bool = False  #: a question beyond the paper (its future work), not a claim of it
    confirm_seeds: int = MIN_SEEDS
    budget: Budget | None = None
    cost_note: str = ""

    @property
    def source(self) -> str:
        return "The hypothesis" if self.beyond else "The paper's claim"

    def label(self, row: str, col: str, arm: str) -> str:
        return SEP.join((row, col, arm))

    def identical_columns(self, rows: Rows) -> list[tuple[str, str, list[str]]]:
        """Pairs of columns whose runs are identical in every arm and seed of some rows (the
        swept option changed no decision there): ``(column, column, [row, ...])``."""

        def key(row: str, c: str) -> list:
            return [
                [r.get("mean_tracking_error") for r in rows[self.label(row, c, a)]]
                for a, _ in self.arms
            ]

        cols, out = [c for c, _ in self.cols], []
        for i, a in enumerate(cols):
            for b in cols[i + 1 :]:
                same = [row for row, _ in self.rows if key(row, a) == key(row, b)]
                if same:
                    out.append((a, b, same))
        return out

    def figure(self) -> Figure:
        """The study as a :class:`Figure` the runner executes: every condition × arm."""
        runs = tuple(
            (self.label(r, c, a), (*r_ov, *c_ov, *a_ov))
            for r, r_ov in self.rows
            for c, c_ov in self.cols
            for a, a_ov in self.arms
        )
        if self.budget is not None:  # after the grid's runs, which stay as they are
            runs += tuple(
                (self.label(r, c, a), (*r_ov, *c_ov, *a_ov))
                for r, r_ov in self.rows
                if r in self.budget.rows
                for c, c_ov in self.cols
                for a, a_ov in self.budget.arms
            )
        return Figure(
            self.id, self.title, runs, self.common, self.seeds, claim=self.judge, study=self
        )

    def conditions(self) -> list[tuple[str, str]]:
        """Every condition ``(row, column)``, row-major (the order of the Holm family)."""
        return [(r, c) for r, _ in self.rows for c, _ in self.cols]

    def survivors(self, claim: Claim) -> list[tuple[tuple[str, str], str]]:
        """The conditions whose deciding test survived Holm in ``claim`` (the exploratory
        stage's), for or against, with that role: what the held-out stage confirms."""
        roles = claim.finding.decision.roles
        return [
            (cond, role)
            for cond, role in zip(self.conditions(), roles, strict=True)
            if role in ("for", "against")
        ]

    def confirmation_figure(self, conditions: Sequence[tuple[str, str]]) -> Figure:
        """The held-out stage as a :class:`Figure`: every arm of ``conditions`` (the grid's
        overrides), at seeds ``CONFIRM_START..CONFIRM_START + confirm_seeds - 1``."""
        rows, cols = dict(self.rows), dict(self.cols)
        runs = tuple(
            (self.label(r, c, a), (*rows[r], *cols[c], *a_ov))
            for r, c in conditions
            for a, a_ov in self.arms
        )
        return Figure(
            self.id,
            f"{self.title} (held-out confirmation)",
            runs,
            self.common,
            self.confirm_seeds,
            study=self,
            seed_start=CONFIRM_START,
        )

    def confirm(
        self, claim: Claim, rows: Rows | None = None, seeds: Sequence[int] = ()
    ) -> Confirmation:
        """The held-out confirmation of ``claim`` (the exploratory stage's) on ``rows`` (the
        runs of :meth:`confirmation_figure` at ``seeds``): each surviving condition's
        deciding test again, one Holm family over them."""
        survivors = self.survivors(claim)
        if not survivors:
            return Confirmation((), (), tuple(seeds), None)
        cells = []
        for (r, c), _ in survivors:
            sub = {a: rows[self.label(r, c, a)] for a, _ in self.arms}
            cells.append((f"{r}, {c}", _named(f"{r}, {c}", self.test(sub))))
        found = finding(self.claim, self.test_name, [cells], self.unit, self.source)
        return Confirmation(
            tuple(cond for cond, _ in survivors),
            tuple(role for _, role in survivors),
            tuple(seeds),
            found,
        )

    def budget_finding(self, rows: Rows) -> Finding | None:
        """The claim's test with the budget-scaled arms in place of the fixed-budget ones
        (:class:`Budget`), over the conditions that have them: its own Holm family."""
        b = self.budget
        if b is None:
            return None
        cells = []
        for r, _ in self.rows:
            if r not in b.rows:
                continue
            line = []
            for c, _ in self.cols:
                sub = {b.base_arm: rows[self.label(r, c, b.base_arm)]} | {
                    a: rows[self.label(r, c, a)] for a, _ in b.arms
                }
                line.append((f"{r}, {c}", _named(f"{r}, {c}", b.test(sub))))
            cells.append(line)
        return finding(b.claim, b.test_name, cells, self.unit, self.source)

    def budget_tests(self, rows: Rows) -> list[tuple[str, Result]]:
        """Each budget-scaled arm against the fixed-budget arm of the same H, per condition
        (paired, mean tracking error): what the larger search changes."""
        b = self.budget
        if b is None:
            return []
        out = []
        for r, _ in self.rows:
            if r not in b.rows:
                continue
            for c, _ in self.cols:
                for (a, _), fixed in zip(b.arms, b.fixed, strict=True):
                    out.append(
                        (
                            f"{r}, {c}: {a} − {fixed}, mean tracking error (°)",
                            stats.paired(
                                values(rows, self.label(r, c, a), "mean_tracking_error"),
                                values(rows, self.label(r, c, fixed), "mean_tracking_error"),
                            ),
                        )
                    )
        return out

    def judge(self, rows: Rows) -> Claim:
        """Every condition's deciding test, the extras beside, and the :class:`Finding`."""
        cells, also, tests = [], [], []
        for r, _ in self.rows:
            line, also_line = [], []
            for c, _ in self.cols:
                sub = {a: rows[self.label(r, c, a)] for a, _ in self.arms}
                line.append((f"{r}, {c}", _named(f"{r}, {c}", self.test(sub))))
                if self.also is not None:
                    also_line.append((f"{r}, {c}", _named(f"{r}, {c}", self.also.test(sub))))
                tests += [Test(f"{r}, {c}: {name}", res) for name, res in self.extra(sub)]
            cells.append(line)
            also.append(also_line)
        tests += [Test(name, res) for name, res in self.budget_tests(rows)]
        found = finding(self.claim, self.test_name, cells, self.unit, self.source)
        second = None
        if self.also is not None:
            a = self.also
            second = finding(a.claim, a.test_name, also, a.unit, self.source)
        note = "" if second is None else f"{second.sentence} Verdict: {second.verdict}."
        return Claim(
            self.claim,
            tuple(p for _, p in found.cells),
            tuple(tests),
            note=note,
            finding=found,
            also=second,
        )


def _named(condition: str, p: Primary) -> Primary:
    """A condition's deciding test, named by its condition in the report's tables."""
    ev = dataclasses.replace(p.evidence, name=f"{condition}: {p.evidence.name}")
    return dataclasses.replace(p, evidence=ev)
