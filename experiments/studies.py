"""Mechanism studies: under which conditions does a claim of the paper hold?

Each claim that does not reproduce in ``reports/`` (Fig. 3a, 3b, 3c, 9c, 9d, 9e) gets a
:class:`Study`: the claim's test, repeated over a grid of conditions (two swept axes, e.g.
initial data × predictive variance) that plausibly decide it. A study is run by the figures'
machinery (:func:`Study.figure` is a :class:`~experiments.figures.Figure` whose runs are
conditions × arms and whose claim function judges every condition), and ends in one sentence
generated from the conditions' CIs (:func:`finding`): where the claim holds, where it is
reversed, and that the rest include no effect.

A study's verdict is :func:`pmoloc.analysis.verdicts.decide` over its conditions: every condition's
deciding test (a :class:`~experiments.figures.Primary` with its SESOI) is Holm-adjusted over
the study's conditions, so "the claim holds under some condition" keeps a family-wise error
rate of 5 % however many conditions were tried; *mixed* where surviving conditions point
both ways, *equivalent* where every condition's effect is shown within ±SESOI.

The conditions were chosen after seeing the figures' failures, so a study's finding is
exploratory until it replicates on seeds it has not seen: a study runs in two stages
(:class:`Confirmation`). The exploratory stage runs every condition at seeds ``0..K-1``; the
conditions whose deciding test survives Holm there, for or against the claim
(:meth:`Study.survivors`), are run again at fresh seeds ``1000..1000+K'-1`` (``K' ≥ 10``) and
their tests judged once more, Holm over the confirmed conditions at α = 0.05. The set to
confirm is chosen by the exploratory data and tested on independent seeds, so the
confirmatory test keeps its error rate; a list fixed in advance would go stale whenever the
code changes what the exploration finds. A study with no surviving condition confirms
nothing and runs no second stage.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from experiments.figures import (
    FIGURES,
    PAPER,
    Claim,
    Figure,
    Primary,
    Rows,
    Test,
    event_times,
    iterations_primary,
    magnitude,
    per_seed,
    primary,
    slope_primary,
    values,
)
from pmoloc.analysis import stats, verdicts

Level = tuple[str, tuple[str, ...]]  #: a value of a swept axis: (label, Hydra overrides)
Result = stats.Comparison | stats.Trend | stats.Rate | verdicts.Evidence  #: reported beside
SEP = " · "  #: joins row, column and arm in a run's label


def estimate(result: Result) -> float:
    """The number a test is about: mean difference, mean slope or rate."""
    if isinstance(result, stats.Comparison):
        return result.mean_diff
    if isinstance(result, stats.Trend):
        return result.mean_slope
    return result.rate


#: a condition's role (:data:`pmoloc.analysis.verdicts.ROLES`) as the heatmap's word for it
CELL_WORDS = {
    "for": "reproduced",
    "against": "contradicted",
    "negligible": "equivalent",
    "equivalent": "equivalent",
    "open": "inconclusive",
}


@dataclass(frozen=True)
class Finding:
    """A study's conclusion over its conditions (``R x C`` grids, row-major)."""

    verdict: str  #: a word of :data:`pmoloc.analysis.verdicts.WORDS`
    sentence: str  #: the one sentence a reader can trust, generated from the tests
    verdicts: tuple[tuple[str, ...], ...]  #: per condition: its part (CELL_WORDS)
    estimate: np.ndarray
    ci_low: np.ndarray
    ci_high: np.ndarray
    decision: verdicts.Decision | None = None
    cells: tuple[tuple[str, Primary], ...] = ()  #: (condition, deciding test), row-major


def _where(cells: Sequence[tuple[str, Primary]], unit: str, adjusted: dict[str, float]) -> str:
    def one(label: str, p: Primary) -> str:
        e = p.evidence
        ci = f" [{e.ci_low:+.2f}, {e.ci_high:+.2f}]" if math.isfinite(e.ci_low) else ""
        return f"{label} ({e.estimate:+.2f}{unit}{ci}, Holm p = {adjusted[label]:.3g})"

    return "; ".join(one(label, p) for label, p in cells)


def finding(
    claim: str,
    test: str,
    cells: Sequence[Sequence[tuple[str, Primary]]],
    unit: str = "",
    source: str = "The paper's claim",
) -> Finding:
    """Conclude a study from its conditions' deciding tests, one Holm family.

    Args:
        claim: the paper's claim, as a clause ("the saturating cost tracks better than the
            quadratic one").
        test: what each condition's test estimates, with its claimed side ("saturating −
            quadratic, mean tracking error, < 0").
        cells: ``R x C`` of ``(condition label, Primary)``.
        unit: appended to the estimates in the sentence.
        source: whose claim it is, the sentence's subject ("The hypothesis" for the studies
            that go beyond the paper).
    """
    flat = [c for row in cells for c in row]
    decision = verdicts.decide([p.evidence for _, p in flat])
    role = {label: r for (label, _), r in zip(flat, decision.roles, strict=True)}
    adjusted = {label: q for (label, _), q in zip(flat, decision.adjusted_p, strict=True)}
    holds = [c for c in flat if role[c[0]] == "for"]
    against = [c for c in flat if role[c[0]] == "against"]
    small = [c for c in flat if role[c[0]] in ("negligible", "equivalent")]
    n = len(flat)
    head = f"{source} that {claim}"
    how = f"{test}; Holm over the {n} conditions, SESOI ±{flat[0][1].evidence.sesoi:g}{unit}"
    parts = []
    if holds:
        parts.append(
            f"holds under {len(holds)} of the {n} tried conditions ({how}): "
            f"{_where(holds, unit, adjusted)}"
        )
    else:
        parts.append(f"holds under none of the {n} tried conditions ({how})")
    if against:
        parts.append(f"it is reversed under {_where(against, unit, adjusted)}")
    if small:
        parts.append(f"{len(small)} show an effect within ±SESOI (equivalent)")
    rest = n - len(holds) - len(against) - len(small)
    if rest:
        parts.append(f"{'the other ' if rest < n else ''}{rest} decide nothing at this many seeds")
    text = f"{head} " + "; ".join(parts)
    if decision.underpowered:
        text += " (underpowered: see the power analysis)"
    est = np.array([[p.evidence.estimate for _, p in row] for row in cells], dtype=float)
    return Finding(
        decision.verdict,
        text + ".",
        tuple(tuple(CELL_WORDS[role[label]] for label, _ in row) for row in cells),
        est,
        np.array([[p.evidence.ci_low for _, p in row] for row in cells], dtype=float),
        np.array([[p.evidence.ci_high for _, p in row] for row in cells], dtype=float),
        decision,
        tuple(flat),
    )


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


MIN_SEEDS = 10  #: the fewest seeds a study should run at (the power floor, docs/verdicts.md)
CONFIRM_START = 1000  #: the held-out confirmation's first seed (the exploration: 0..K-1)


@dataclass(frozen=True)
class Confirmation:
    """A study's held-out confirmation: its surviving conditions judged again at fresh seeds.

    Attributes:
        conditions: the confirmed conditions ``(row, column)``, in the grid's order.
        explored: each one's role in the exploratory stage (``for`` / ``against``).
        seeds: the fresh seeds.
        finding: the confirmatory finding (Holm over ``conditions``); ``None``: nothing to
            confirm.
    """

    conditions: tuple[tuple[str, str], ...]
    explored: tuple[str, ...]
    seeds: tuple[int, ...]
    finding: Finding | None

    @property
    def replicated(self) -> tuple[bool, ...]:
        """Per condition: its test survives Holm again, on the same side."""
        if self.finding is None:
            return ()
        now = self.finding.decision.roles
        return tuple(a == b for a, b in zip(self.explored, now, strict=True))

    @property
    def word(self) -> str:
        """``replicates`` (every confirmed condition), ``partly replicates``, ``does not
        replicate``, or ``nothing to confirm``."""
        if self.finding is None:
            return "nothing to confirm"
        k = sum(self.replicated)
        if k == len(self.conditions):
            return "replicates"
        return "partly replicates" if k else "does not replicate"

    def sentence(self) -> str:
        """What the held-out stage found, in one line."""
        if self.finding is None:
            return (
                "No condition survived Holm in the exploratory stage, so there is nothing "
                "to confirm (no held-out runs)."
            )
        d = self.finding.decision
        n = len(self.conditions)
        parts = []
        for (r, c), was, now, q, p in zip(
            self.conditions, self.explored, d.roles, d.adjusted_p, self.finding.cells, strict=True
        ):
            e = p[1].evidence
            ok = "replicates" if was == now else "does not replicate"
            parts.append(
                f"{r}, {c} ({was} → {now}: {e.estimate:+.2f} [{e.ci_low:+.2f}, "
                f"{e.ci_high:+.2f}], Holm p = {q:.3g}; {ok})"
            )
        return (
            f"{sum(self.replicated)} of the {n} surviving condition(s) replicate at seeds "
            f"{self.seeds[0]}-{self.seeds[-1]} (n = {len(self.seeds)}; the same test, Holm "
            f"over the {n} confirmed condition(s), α = 0.05; confirmatory verdict: "
            f"{d.verdict}): " + "; ".join(parts) + "."
        )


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


# ---------------------------------------------------------------- the conditions
def _init(n: int, high: float | None) -> tuple[str, ...]:
    """``n`` random initial actions, in ``[0, high]`` kPa (``None``: the full input range)."""
    return (f"loop.num_init_samples={n}",) + (() if high is None else (f"loop.init_high={high}",))


LOW = 70  #: kPa: actuator A's initial actions below it cover 0-60° (Fig. 9e's protocol)
LATENT, TOTAL = "++controller.variance=latent", "++controller.variance=total"
RANDOM, GRID = "++controller.candidates=random", "++controller.candidates=grid"
SURROGATE_RANDOM_INIT = ("plant=gp_surrogate", "plant.init_dataset=null")  # N random actions


def _mean_error_diff(a: str, b: str) -> Callable[[Rows], Primary]:
    def test(rows: Rows) -> Primary:
        ea, eb = values(rows, a, "mean_tracking_error"), values(rows, b, "mean_tracking_error")
        return primary(
            "error",
            f"{a} − {b}, mean tracking error (°), < 0",
            ea - eb,
            "less",
            magnitude(np.r_[ea, eb]),
        )

    return test


def _cost_extra(rows: Rows) -> list[tuple[str, Result]]:
    return [
        (
            "saturating − quadratic, overshoot (%)",
            stats.paired(
                values(rows, "saturating", "overshoot_pct"),
                values(rows, "quadratic", "overshoot_pct"),
            ),
        )
    ]


SIGMAS = (0.01, 0.1, 1.0)


def _sigma_test(rows: Rows) -> Primary:
    levels = {f"σc={s}": rows[f"σc={s}"] for s in SIGMAS}
    return slope_primary("overshoot", levels, "overshoot_pct", "greater", True, "overshoot (%)")


def _sigma_extra(rows: Rows) -> list[tuple[str, Result]]:
    grid = np.stack([values(rows, f"σc={s}", "mean_tracking_error") for s in SIGMAS])
    return [("mean tracking error (°) vs log10 σc", stats.trend(SIGMAS, grid, None, log_x=True))]


def _lambda_test(rows: Rows) -> Primary:
    a = values(rows, "λ=0.01", "final_tracking_error")
    b = values(rows, "λ=0.1", "final_tracking_error")
    return primary(
        "error",
        "λ=0.01 − λ=0.1, final tracking error (°), > 0",
        a - b,
        "greater",
        magnitude(np.r_[a, b]),
    )


def _lambda_extra(rows: Rows) -> list[tuple[str, Result]]:
    return [
        (
            "λ=0.01 − λ=0.1, mean tracking error (°)",
            stats.paired(
                values(rows, "λ=0.01", "mean_tracking_error"),
                values(rows, "λ=0.1", "mean_tracking_error"),
            ),
        )
    ]


def _ilmpc_test(rows: Rows) -> Primary:
    return iterations_primary(
        "PMOLOC − ILMPC, iterations to ε (first hit), < 0",
        event_times(rows, "PMOLOC", "converged_iteration"),
        event_times(rows, "ILMPC", "converged_iteration"),
        "less",
    )


def _ilmpc_extra(rows: Rows) -> list[tuple[str, Result]]:
    return [
        (
            "PMOLOC − ILMPC, iterations to sustained ε (log-rank)",
            verdicts.logrank_evidence(
                "PMOLOC − ILMPC, iterations to sustained ε",
                *event_times(rows, "PMOLOC", "sustained_iteration"),
                *event_times(rows, "ILMPC", "sustained_iteration"),
                "less",
                1.0,
            ),
        ),
        (
            "PMOLOC − ILMPC, mean tracking error (°)",
            stats.paired(
                values(rows, "PMOLOC", "mean_tracking_error"),
                values(rows, "ILMPC", "mean_tracking_error"),
            ),
        ),
    ]


def _first_last(row: dict) -> tuple[float, float]:
    errs = [it["tracking_error"] for it in row["iterations"]]
    return float(np.mean(errs[-3:])), float(np.mean(errs[:2]))


def _small_data_test(rows: Rows) -> Primary:
    last_first = np.array([_first_last(r) for r in rows["PMOLOC"]])
    return primary(
        "error",
        "mean error of the last three − first two commands (°), < 0",
        last_first[:, 0] - last_first[:, 1],
        "less",
        magnitude(last_first),
    )


def _overshoot_below_5(rows: Rows) -> Primary:
    over = values(rows, "PMOLOC", "overshoot_pct")
    return primary(
        "overshoot", "overshoot of the final step (%) − 5, < 0", over - 5.0, "less", magnitude(over)
    )


def _steps(low: float, high: float, n: int = 8) -> str:
    return "reference.values=[" + ",".join(str(low if k % 2 == 0 else high) for k in range(n)) + "]"


# ---------------------------------------------------------------- beyond the paper
# Section VI-C's future work: multi-step decisions, uncertainty propagation, and a
# model with input history. The plants: the three designs, and three variants of A whose
# physics a one-step model of [angle, pressure] captures less well.
PLANTS: tuple[Level, ...] = (
    ("A", ("actuator=A",)),
    ("B", ("actuator=B",)),
    ("C", ("actuator=C",)),
    (
        "A, creep-heavy",
        ("actuator=A", "actuator.physics.creep_fraction=0.3", "actuator.physics.tau_creep=2.0"),
    ),
    (
        "A, strongly hysteretic",
        (
            "actuator=A",
            "actuator.physics.hysteresis_weights=[0.25,0.25,0.25]",
            "actuator.physics.hysteresis_thresholds=[5.0,12.0,25.0]",
        ),
    ),
    (
        "A, slow (τ valve 0.4 s, τ bend 0.3 s)",
        ("actuator=A", "actuator.physics.tau_valve=0.4", "actuator.physics.tau_mech=0.3"),
    ),
    (
        "A, very slow (τ valve 1 s, τ bend 1 s)",
        ("actuator=A", "actuator.physics.tau_valve=1.0", "actuator.physics.tau_mech=1.0"),
    ),
)
TRACKS: tuple[Level, ...] = (
    (
        "sines",
        (
            "reference=varying",
            "reference.num_steps=0",
            "reference.num_sines=4",
            "reference.num_ramps=0",
        ),
    ),
    (
        "ramps",
        (
            "reference=varying",
            "reference.num_steps=0",
            "reference.num_sines=0",
            "reference.num_ramps=6",
        ),
    ),
    ("steps", ("reference=random_steps", "reference.num_steps=6")),
)
HORIZONS = (1, 3, 5, 10)
BASE_SAMPLES, BASE_ELITES = 64, 8  #: conf/controller/pmoloc_mpc.yaml's CEM budget
SCALED_HORIZONS = (3, 10)  #: the horizons also run with the budget scaled with H
HISTORIES = (0, 1, 2)
MPC = ("controller=pmoloc_mpc", "controller.propagation=mean")
FITC = "mm, FITC m=20"  #: moment matching through the GP's sparse approximation


def _over(
    levels: Sequence[float], name: str, key: str, expect: str, log_x: bool
) -> Callable[[Rows], Primary]:
    def test(rows: Rows) -> Primary:
        sub = {f"{name}={v}": rows[f"{name}={v}"] for v in levels}
        side = {"decreasing": "less", "increasing": "greater"}.get(expect, expect)
        return slope_primary("error", sub, key, side, log_x, "mean tracking error (°)")

    return test


def _against_first(levels: Sequence[int], name: str, keys: Sequence[tuple[str, str]]):
    """Paired differences of every level against the first, for each ``(key, what)``."""

    def extra(rows: Rows) -> list[tuple[str, Result]]:
        base = f"{name}={levels[0]}"
        return [
            (
                f"{name}={v} − {base}, {what}",
                stats.paired(values(rows, f"{name}={v}", key), values(rows, base, key)),
            )
            for key, what in keys
            for v in levels[1:]
        ]

    return extra


def _scaled_arm(h: int) -> Level:
    """H steps with CEM's samples and elites ``H ×`` the fixed budget's: the same sequences
    per decision variable (and elite fraction) as H = 1's."""
    return (
        f"H={h}, {h * BASE_SAMPLES} samples",
        (
            *MPC,
            f"controller.horizon={h}",
            f"controller.samples={h * BASE_SAMPLES}",
            f"controller.elites={h * BASE_ELITES}",
        ),
    )


def _scaled_test(rows: Rows) -> Primary:
    """The slope over H = 1 and the budget-scaled arms (in that order in ``rows``)."""
    return slope_primary(
        "error", rows, "mean_tracking_error", "less", True, "mean tracking error (°)"
    )


def ms_per_decision(row: dict) -> float:
    """A run's decision compute per decision, ms (its segments are of equal length: the
    decisions of one iteration are the data rows it added)."""
    its = row.get("iterations") or []
    if len(its) < 2 or row.get("policy_time_s") is None:
        return math.nan
    per_iteration = its[1]["num_data"] - its[0]["num_data"]
    return 1e3 * float(row["policy_time_s"]) / (per_iteration * len(its))


def _costs_more(a: str, b: str) -> Callable[[Rows], Primary]:
    def test(rows: Rows) -> Primary:
        ma, mb = per_seed(rows, a, ms_per_decision), per_seed(rows, b, ms_per_decision)
        return primary(
            "decision_ms",
            f"{a} − {b}, compute per decision (ms), > 0",
            ma - mb,
            "greater",
            magnitude(np.r_[ma, mb]),
        )

    return test


def _model_rmse_lower(rows: Rows) -> Primary:
    a, b = values(rows, "k=2", "model_rmse_deg_mean"), values(rows, "k=0", "model_rmse_deg_mean")
    return primary(
        "model_rmse",
        "k=2 − k=0, model one-step RMSE (°), < 0",
        a - b,
        "less",
        magnitude(np.r_[a, b]),
    )


ERROR_KEYS = (
    ("mean_tracking_error", "mean tracking error (°)"),
    ("final_tracking_error", "final iteration's tracking error (°)"),
    ("overshoot_pct", "overshoot (%, steps)"),
    ("settling_time_s", "settling time (s, steps)"),
)

BEYOND_LIST = [
    Study(
        id="study-horizon",
        title="Receding horizon: does deciding H steps ahead track better?",
        claim="a longer horizon tracks better than the one-step decision",
        figures="Section VI-C (future work: multi-step prediction)",
        question="PMOLOC decides one step ahead. `controller=pmoloc_mpc` optimises H pressures "
        "with the "
        "same GP, cost and virtual action (CEM, 64 sequences × 3 iterations, the reference's "
        "future values as targets, the mean trajectory through the GP with each step's "
        "predictive variance in the cost) and applies the first; H = 1 is PMOLOC decision for "
        "decision. A horizon can only help where the next angle does not settle within one "
        "control period (0.1 s): the three designs (valve and bending lags of 0.02-0.04 s), "
        "creep and hysteresis (slow or path-dependent states the model does not see), and "
        "two slow variants of A (lags of 3-4 and of 10 control periods), on sines and ramps "
        "(where the future targets differ from the present one) and random steps (where "
        "overshoot and settling are defined).",
        rows=PLANTS,
        cols=TRACKS,
        row_name="plant",
        col_name="reference",
        arms=tuple((f"H={h}", (*MPC, f"controller.horizon={h}")) for h in HORIZONS),
        test=_over(HORIZONS, "H", "mean_tracking_error", "decreasing", True),
        test_name="slope of mean tracking error (°) per decade of H, < 0",
        unit=" °/decade",
        favourable="less",
        extra=_against_first(HORIZONS, "H", ERROR_KEYS),
        seeds=5,
        cost_note="its 420 runs took 1472 s of compute at 5 seeds, the H = 10 arms ~7 s "
        "each; 10 seeds would double that, and no cheaper run keeps the same search",
        beyond=True,
        budget=Budget(
            rows=("A",),
            arms=tuple(_scaled_arm(h) for h in SCALED_HORIZONS),
            fixed=tuple(f"H={h}" for h in SCALED_HORIZONS),
            base_arm="H=1",
            claim="a longer horizon, its search budget scaled with H, tracks better than the "
            "one-step decision",
            test_name="slope of mean tracking error (°) per decade of H over H = 1 and the "
            "budget-scaled H = 3, 10, < 0",
            test=_scaled_test,
            what="The grid keeps CEM at 64 sequences × 3 iterations at every H, so a longer "
            "horizon is also a weaker search (64 sequences for 10 decision variables). These "
            "arms give H = 3 and H = 10 the same sequences per decision variable as H = 1's "
            f"(samples {SCALED_HORIZONS[0] * BASE_SAMPLES} and "
            f"{SCALED_HORIZONS[1] * BASE_SAMPLES}, elites scaled alike, 3 iterations) on "
            "actuator A and the three references; H = 1 is shared with the grid. Cost, measured "
            "per decision (N = 300, one core): H = 3 at 192 samples 1.8× and H = 10 at 640 "
            "samples 6.8× the fixed-budget arm's decision time (≈ 0.5 s a decision at H = 10: "
            "slower than the 0.1 s control period, so a budget a rig could not run in real "
            "time); with the H = 10 runs at ~7 s, ≈ 50 s per scaled H = 10 run and ≈ 6 s per "
            "scaled H = 3 run, ≈ 13 min of compute for the 30 runs at 5 seeds.",
        ),
        also=SecondClaim(
            claim="H = 10 costs more compute per decision than H = 1",
            test_name="H=10 − H=1, compute per decision (ms), > 0",
            unit=" ms",
            test=_costs_more("H=10", "H=1"),
        ),
    ),
    Study(
        id="study-propagation",
        title="Uncertainty over the horizon: moment matching, mean, particles",
        claim="propagating the uncertainty by moment matching tracks better than the mean "
        "trajectory",
        figures='Section VI-C (future work: "random sampling may be insufficient for long-term '
        'predictions")',
        question="Over a horizon the predicted state becomes uncertain; moment matching (PILCO's, "
        "the "
        "same code) carries its mean and covariance exactly from step to step, the mean "
        "trajectory ignores the accumulated uncertainty, particles sample it (16 per "
        "sequence). Moment matching through the exact GP costs 3 N × N exponentials per "
        "sequence and step; through its FITC approximation on 20 fitted inducing inputs "
        "(`controller.inducing=20`, pilco-matlab's gp1) 3 × 20 × 20, and the fourth arm asks "
        "whether that approximation changes the closed loop. Uncertainty can only change a "
        "decision where the predicted spread is not small against the cost's width: the "
        "table's σc = 0.1 (13° on A) and a narrow σc = 0.02 (2.6°). H = 3, CEM with 16 "
        "sequences × 2 iterations for all, on A and its very slow variant, where the horizon "
        "matters (study-horizon), tracking sines.",
        rows=(PLANTS[0], PLANTS[-1]),
        cols=(
            ("sines, σc = 0.1", ("controller.sigma_c=0.1",)),
            ("sines, σc = 0.02", ("controller.sigma_c=0.02",)),
        ),
        row_name="plant",
        col_name="reference, cost width",
        arms=(
            *(
                (p, ("controller=pmoloc_mpc", f"controller.propagation={p}"))
                for p in ("mean", "mm", "particles")
            ),
            (
                FITC,
                ("controller=pmoloc_mpc", "controller.propagation=mm", "controller.inducing=20"),
            ),
        ),
        test=_mean_error_diff("mm", "mean"),
        test_name="mm − mean, mean tracking error (°), < 0",
        unit="°",
        favourable="less",
        extra=lambda rows: [
            *(
                (
                    f"{a} − {b}, mean tracking error (°)",
                    stats.paired(
                        values(rows, a, "mean_tracking_error"),
                        values(rows, b, "mean_tracking_error"),
                    ),
                )
                for a, b in (("particles", "mean"), (FITC, "mm"))
            ),
            *(
                (
                    f"{a} − mean, compute per decision (ms)",
                    stats.paired(
                        per_seed(rows, a, ms_per_decision), per_seed(rows, "mean", ms_per_decision)
                    ),
                )
                for a in ("mm", FITC)
            ),
        ],
        common=(
            *TRACKS[0][1],
            "controller.horizon=3",
            "controller.samples=16",
            "controller.iterations=2",
        ),
        seeds=5,
        cost_note="its 80 runs took 625 s of compute at 5 seeds (moment matching through "
        "the exact GP dominates); 10 seeds would double that",
        beyond=True,
    ),
    Study(
        id="study-history",
        title="A hysteresis-aware model: the last k angles, pressures and commands",
        claim="a GP with input history (NARX, k past steps) tracks better than the one of [angle, "
        "pressure, u]",
        figures="Section VI-C (the actuators are hysteretic; the model's input is the "
        "present state only)",
        question="Hysteresis and creep make the next angle depend on the path, not only on the "
        "present "
        "angle and pressure. `controller.model.history: k` adds the last k angles, pressures "
        "and commands to the GP's input (PMOLOC, one-step decisions, everything else as "
        "Table I). The model's one-step error on each iteration's new transitions "
        "(`model_rmse_deg`) is reported beside.",
        rows=PLANTS,
        cols=TRACKS,
        row_name="plant",
        col_name="reference",
        arms=tuple(
            (f"k={k}", ("controller=pmoloc", f"controller.model.history={k}")) for k in HISTORIES
        ),
        test=_over(HISTORIES, "k", "mean_tracking_error", "decreasing", False),
        test_name="slope of mean tracking error (°) per step of history, < 0",
        unit=" °/step",
        favourable="less",
        extra=_against_first(
            HISTORIES,
            "k",
            (
                *ERROR_KEYS,
                ("model_rmse_deg_mean", "model one-step RMSE (°)"),
                ("model_time_s", "model learning (s per run)"),
            ),
        ),
        seeds=10,
        beyond=True,
        also=SecondClaim(
            claim="k = 2 lowers the model's one-step error",
            test_name="k=2 − k=0, model one-step RMSE (°), < 0",
            unit="°",
            test=_model_rmse_lower,
        ),
    ),
]

STUDY_LIST = [
    Study(
        id="study-cost",
        title="Saturating vs quadratic cost: initial data, variance, candidates",
        claim="the saturating cost tracks better than the quadratic one",
        figures="fig9d",
        question="With dense initial data the one-step predictive variance is nearly the same for "
        "every "
        "candidate, so both expected costs have the argmin of |μ − r| and the two controllers "
        "act alike. The costs differ only where the variance differs between candidates: "
        "little or one-sided initial data (N random actions in the full input range or in "
        "0-70 kPa, i.e. 0-60°), the model's own (latent) variance rather than the total one "
        "with the observation noise, random rather than grid candidates (the paper's), and "
        "the GP surrogate (Section IV), whose sampled noise is larger than the simulator's.",
        rows=(
            ("sim, N=10, 0–60°", _init(10, LOW)),
            ("sim, N=10, full", _init(10, None)),
            ("sim, N=120, full", _init(120, None)),
            ("GP surrogate, N=10, 0–60°", (*SURROGATE_RANDOM_INIT, *_init(10, LOW))),
        ),
        cols=(
            ("latent, random", (LATENT, RANDOM)),
            ("total, random", (TOTAL, RANDOM)),
            ("latent, grid", (LATENT, GRID)),
        ),
        row_name="plant, initial data (N, range)",
        col_name="variance in the cost, candidates",
        arms=(
            ("saturating", ("controller=pmoloc",)),
            ("quadratic", ("controller=pmoloc_quadratic",)),
        ),
        test=_mean_error_diff("saturating", "quadratic"),
        test_name="saturating − quadratic, mean tracking error (°), < 0",
        unit="°",
        favourable="less",
        extra=_cost_extra,
        common=("actuator=A",),
        seeds=10,
    ),
    Study(
        id="study-sigma",
        title="The cost width σc: initial data and variance",
        claim="a larger cost width σc gives more overshoot",
        figures="fig3b",
        question="σc only matters when the predictive variance differs between candidates (the "
        "expected saturating cost's dependence on σc is through σc² + s²). The study repeats "
        "Fig. 3b's trend test on the GP surrogate of A with the paper's D2 initial data "
        "(N = 120) and with 10 random initial actions in 0-60°, each with the latent and the "
        "total variance in the cost (random candidates).",
        rows=(
            ("N=10, 0–60°", (*SURROGATE_RANDOM_INIT, *_init(10, LOW))),
            ("N=120 (D2)", ("plant=gp_surrogate",)),
        ),
        cols=(("latent", (LATENT,)), ("total", (TOTAL,))),
        row_name="initial data",
        col_name="variance in the cost",
        arms=tuple((f"σc={s}", (f"controller.sigma_c={s}",)) for s in SIGMAS),
        test=_sigma_test,
        test_name="slope of overshoot (%) per decade of σc, > 0",
        unit=" %/decade",
        favourable="greater",
        extra=_sigma_extra,
        common=("actuator=A", RANDOM),
        seeds=10,
    ),
    Study(
        id="study-lambda",
        title="The virtual-action gain λ: model bias and step size",
        claim="λ = 0.01 misses the reference (larger final error than λ = 0.1)",
        figures="fig3c",
        question="The virtual action corrects the bias of the model online, at the rate λ. Where "
        "the "
        "model has little bias (the GP surrogate: the plant is itself a GP fitted to similar "
        "data) λ cannot matter; the study adds bias the learned one-step model does not "
        "capture: the physical simulator (hysteresis), and its creep tripled (slow dynamics "
        "outside the model's state), at small (55°↔65°) and large (35°↔95°) alternating steps.",
        rows=(
            ("GP surrogate", ("plant=gp_surrogate",)),
            ("simulator", ()),
            ("simulator, 3× creep", ("actuator.physics.creep_fraction=0.18",)),
        ),
        cols=(
            ("steps ±10°", ("reference=steps", _steps(55, 65))),
            ("steps ±60°", ("reference=steps", _steps(35, 95))),
        ),
        row_name="plant (model bias)",
        col_name="reference step size",
        arms=(
            ("λ=0.01", ("controller.error_gain=0.01",)),
            ("λ=0.1", ("controller.error_gain=0.1",)),
        ),
        test=_lambda_test,
        test_name="λ=0.01 − λ=0.1, final tracking error (°), > 0",
        unit="°",
        favourable="greater",
        extra=_lambda_extra,
        common=("actuator=A", *PAPER),
        seeds=10,
    ),
    Study(
        id="study-ilmpc",
        title="PMOLOC vs ILMPC over actuators and fabrication units",
        claim="ILMPC needs more iterations than PMOLOC to reach ε",
        figures="fig9c",
        question="Fig. 9c compares the two on one actuator. The ILMPC baseline is a reconstruction "
        "(its paper is not available), and how many iterations either needs depends on how "
        "well its model fits the actuator: the study repeats the comparison on the three "
        "designs A, B, C, nominal and a fabricated unit (plant.unit=1).",
        rows=(("A", ("actuator=A",)), ("B", ("actuator=B",)), ("C", ("actuator=C",))),
        cols=(("nominal", ()), ("unit 1", ("plant.unit=1",))),
        row_name="actuator",
        col_name="fabrication",
        arms=(("PMOLOC", ("controller=pmoloc", *PAPER)), ("ILMPC", ("controller=ilmpc",))),
        test=_ilmpc_test,
        test_name="PMOLOC − ILMPC, iterations to ε (first hit; censored at run end; log-rank), < 0",
        unit=" iterations",
        favourable="less",
        extra=_ilmpc_extra,
        common=(),
        seeds=10,
    ),
    Study(
        id="study-small-data",
        title="Learning from little data on the GP surrogate: data size, noise",
        claim="the first steps are poor and online learning makes the last ones good (last three "
        "commands tracked better than the first two)",
        figures="fig9e, fig3a",
        question="Fig. 9e starts from 10 samples in 0-60° and expects poor first steps; on the GP "
        "surrogate (Fig. 3a) the plant's sampled noise also drives the overshoot. The study "
        "varies the initial data (N random actions in 0-60°) and the surrogate's noise "
        "(sampled as the paper's protocol, or the GP mean: noise-free), on 8 random steps; "
        "Fig. 3a's overshoot claim is judged on the same runs (the second finding).",
        rows=(("N=10", _init(10, LOW)), ("N=30", _init(30, LOW)), ("N=120", _init(120, LOW))),
        cols=(("sampled noise", ()), ("GP mean (no noise)", ("plant.sample=false",))),
        row_name="initial data (0–60°)",
        col_name="surrogate's noise",
        arms=(("PMOLOC", ()),),
        test=_small_data_test,
        test_name="mean error of the last three − first two commands (°), < 0",
        unit="°",
        favourable="less",
        common=("actuator=A", *SURROGATE_RANDOM_INIT, "reference.num_steps=8", *PAPER),
        also=SecondClaim(
            claim="the final step overshoots by less than 5 % (Fig. 3a; paper: 2.4 %)",
            test_name="overshoot of the final step (%) − 5, < 0",
            unit=" %",
            test=_overshoot_below_5,
        ),
        seeds=10,
    ),
]
STUDY_LIST += BEYOND_LIST
STUDIES: dict[str, Study] = {s.id: s for s in STUDY_LIST}
#: every entry of ``python -m experiments``: the figures, then the studies
ENTRIES: dict[str, Figure] = {**FIGURES, **{s.id: s.figure() for s in STUDY_LIST}}
