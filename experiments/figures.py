"""The paper's figures as sets of runs over seeds, and their claims as statistical tests.

Each :class:`Figure` names its runs (a label and Hydra overrides on top of
``conf/config.yaml``), how many seeds its report uses, the paper's numbers, how to draw it,
and its claim: a function of the runs' summaries over seeds that returns a :class:`Claim`
(a verdict of :data:`pmoloc.stats.VERDICTS` decided by the tests it lists).
:mod:`experiments.runner` executes them.

Every run of a figure is repeated for seeds ``0..K-1`` (the one ``seed`` of the config feeds
the reference, the plant's noise and unit draw, the initial data and random candidates), and
both sides of a comparison use the same seeds: tests are paired by seed.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pmoloc import stats

Row = dict  #: a run's summary.json (metrics of docs/metrics.md, per-iteration rows) + ``step_duration_s``
Rows = dict[str, list[Row]]  #: label -> one row per seed, aligned by seed across labels


@dataclass(frozen=True)
class Test:
    """One statistical test of a claim.

    Attributes:
        name: what it tests, in words ("PMOLOC − PILCO, mean tracking error (°)").
        result: a :class:`~pmoloc.stats.Comparison`, :class:`~pmoloc.stats.Trend` or
            :class:`~pmoloc.stats.Rate`.
        primary: the claim's verdict combines the primary tests (:func:`pmoloc.stats.combine`);
            the others are reported beside them.
        timing: a test of wall times (machine-dependent: reported with the compute times,
            never primary).
    """

    name: str
    result: stats.Comparison | stats.Trend | stats.Rate
    primary: bool = True
    timing: bool = False

    def __post_init__(self) -> None:
        if self.timing and self.primary:
            raise ValueError(f"a timing test cannot decide a claim: {self.name}")


@dataclass(frozen=True)
class Claim:
    """The paper's claim, what was tested, and the verdict.

    Attributes:
        statement: the paper's claim as tested here, in one sentence.
        tests: the tests; the verdict is that of the primary ones combined.
        note: what a reader should know to interpret the verdict (optional).
    """

    statement: str
    tests: tuple[Test, ...]
    note: str = ""
    finding: Any = None  #: a study's :class:`experiments.studies.Finding` (its verdict rules)

    @property
    def verdict(self) -> str:
        if self.finding is not None:
            return self.finding.verdict
        return stats.combine([t.result.verdict for t in self.tests if t.primary])


@dataclass(frozen=True)
class Figure:
    """One figure of the paper.

    Attributes:
        id: the command-line id (``fig3a`` ...).
        title: what it shows.
        runs: ``(label, overrides)`` pairs; every run also gets the figure's ``common``.
        common: overrides shared by the figure's runs.
        seeds: the number of seeds (0..seeds-1) of its committed report.
        paper: the paper's numbers per label (``{"mean_tracking_error": 3.59, ...}``).
        layout: ``"overlay"`` (one angle axis, runs overlaid) or ``"panels"`` (one per run).
        claim: ``rows -> Claim``, judged on the runs over seeds.
        plot: extra options of :func:`pmoloc.plots.seeds_figure` (``pressure``,
            ``blocked_above``).
        study: the :class:`experiments.studies.Study` this figure runs (``None`` for the
            paper's figures).
    """

    id: str
    title: str
    runs: tuple[tuple[str, tuple[str, ...]], ...]
    common: tuple[str, ...] = ()
    seeds: int = 10
    paper: dict[str, dict[str, float]] = field(default_factory=dict)
    layout: str = "overlay"
    claim: Callable[[Rows], Claim] | None = None
    plot: dict[str, Any] = field(default_factory=dict)
    study: Any = None


# ---------------------------------------------------------------- reading rows
def values(rows: Rows, label: str, key: str) -> np.ndarray:
    """One per-run metric of ``label`` over seeds (``None`` -> NaN)."""
    return np.array([math.nan if r.get(key) is None else float(r[key]) for r in rows[label]])


def per_seed(rows: Rows, label: str, fn: Callable[[Row], float]) -> np.ndarray:
    """``fn(row)`` of ``label`` over seeds."""
    return np.array([float(fn(r)) for r in rows[label]])


def iterations_to(key: str) -> Callable[[Row], float]:
    """Iterations until ``key`` (``converged_iteration``/``sustained_iteration``), counted
    1-based; a run that never gets there counts as its number of iterations + 1 (censored: the
    true number is at least that)."""

    def fn(row: Row) -> float:
        i = row.get(key)
        return len(row["iterations"]) + 1 if i is None else i + 1

    return fn


def settling_or_window(row: Row) -> float:
    """Settling time of the final step; a step that never settles counts as its whole window
    (a lower bound of the true settling time); a zero-size step (< 2°: its overshoot is
    undefined too, ``pmoloc.metrics``) has none and is left out (NaN)."""
    s, over = row.get("settling_time_s"), row.get("overshoot_pct")
    if s is not None and math.isfinite(s):
        return s
    return math.nan if over is None or not math.isfinite(over) else row["step_duration_s"]


def slug(label: str) -> str:
    """A label as a file and metric name: ``"PILCO, cost width 0.1"`` -> ``PILCO__cost_width_0_1``."""
    return "".join(ch if ch.isalnum() else "_" for ch in label).strip("_")


# ---------------------------------------------------------------- the claims
def _claim_fig3a(rows: Rows) -> Claim:
    return Claim(
        "the final step settles fast (< 2 s) with small overshoot (< 5 %); paper: 1 s, 2.4 %.",
        (
            Test("overshoot of the final step (%) < 5",
                 stats.one_sample(values(rows, "PMOLOC", "overshoot_pct"), 5.0, "less")),
            Test("settling time of the final step (s) < 2 (never settled = its 3 s window)",
                 stats.one_sample(per_seed(rows, "PMOLOC", settling_or_window), 2.0, "less")),
            Test("converged (first iteration below ε) in most seeds",
                 stats.rate(values(rows, "PMOLOC", "converged")), primary=False),
        ),
    )  # fmt: skip


def _trend_tests(rows: Rows, key: str, expect: str, log_x: bool, what: str, primary=True,
                 timing=False):  # fmt: skip
    """The trend of ``key`` over all the figure's parameter values (it decides), and each
    adjacent step as a paired comparison beside it (where a trend holds, where it flattens)."""
    labels = list(rows)
    params = [float(label.split("=")[1].split(",")[0]) for label in labels]
    grid = np.stack([values(rows, label, key) for label in labels])
    name = labels[0].split("=")[0]
    tests = [Test(f"{what} {expect} with {name} over {', '.join(labels)}",
                  stats.trend(params, grid, expect, log_x=log_x), primary, timing)]  # fmt: skip
    sign = "greater" if expect == "increasing" else "less"
    for lo, hi in itertools.pairwise(range(len(labels))):
        tests.append(Test(f"{what}, {labels[hi]} − {labels[lo]}",
                          stats.paired(grid[hi], grid[lo], sign), False, timing))  # fmt: skip
    return tests


def _claim_sigma(rows: Rows) -> Claim:
    return Claim(
        "a larger cost width σc gives more overshoot (and oscillation); 0.1 was chosen.",
        (*_trend_tests(rows, "overshoot_pct", "increasing", True, "overshoot (%)"),
         *_trend_tests(rows, "mean_tracking_error", "increasing", True, "mean tracking error (°)",
                       primary=False)[:1]),
        note="slopes per seed against log10 σc.",
    )  # fmt: skip


def _claim_lambda(rows: Rows) -> Claim:
    lo, mid, _ = rows
    return Claim(
        "λ = 0.01 misses the reference (larger final error than λ = 0.1); a larger λ "
        "overshoots more.",
        (Test(f"final tracking error (°), {lo} − {mid} > 0",
              stats.paired(values(rows, lo, "final_tracking_error"),
                           values(rows, mid, "final_tracking_error"), "greater")),
         *_trend_tests(rows, "overshoot_pct", "increasing", False, "overshoot (%)")),
    )  # fmt: skip


def _claim_all_converge(rows: Rows) -> Claim:
    tests = []
    for label in rows:
        tests.append(
            Test(
                f"{label}: converged (first iteration below ε, Algorithm 1's rule)",
                stats.rate(values(rows, label, "converged")),
            )
        )
        sustained = [r.get("sustained_iteration") is not None for r in rows[label]]
        tests.append(Test(f"{label}: sustained (below ε from some iteration to the end)",
                          stats.rate(sustained), primary=False))  # fmt: skip
    return Claim(
        "every design/unit converges without retuning: in most seeds (rate > 50 %, 95 % "
        "Clopper–Pearson interval), by the paper's definition (first iteration below ε).",
        tuple(tests),
        note="the sustained rows test the stricter reading (the error stays below ε); they are "
        "reported, the paper's definition decides.",
    )


def _claim_fig7(rows: Rows) -> Claim:
    return Claim(
        "satisfactory tracking of steps, sines and ramps (mean error < 5°).",
        (Test("mean tracking error (°) < 5",
              stats.one_sample(values(rows, "C varying", "mean_tracking_error"), 5.0, "less")),),
    )  # fmt: skip


def _claim_fig8(rows: Rows) -> Claim:
    def worst_last_two(row: Row) -> float:
        return max(it["relative_error"] for it in row["iterations"][-2:])

    return Claim(
        "the blocked actuator reaches both 50° and 70° (relative error < 5 % on the last two "
        "commands).",
        (Test("worst relative error of the last two commands < 0.05",
              stats.one_sample(per_seed(rows, "blocked at 30°", worst_last_two), 0.05, "less")),),
    )  # fmt: skip


def _claim_better(a: str, b: str, extra: Sequence[str] = (), note: str = ""):
    def claim(rows: Rows) -> Claim:
        def diff(x: str, key: str, expect: str | None, primary: bool) -> Test:
            timing = key == "compute_time_s"
            what = "compute time (s)" if timing else "mean tracking error (°)"
            return Test(f"{x} − {b}, {what}",
                        stats.paired(values(rows, x, key), values(rows, b, key), expect),
                        primary, timing)  # fmt: skip

        tests = [diff(a, "mean_tracking_error", "less", True),
                 diff(a, "compute_time_s", "less", False)]  # fmt: skip
        tests += [diff(x, "mean_tracking_error", None, False) for x in extra]
        return Claim(f"{a} tracks better than {b} (lower mean tracking error).", tuple(tests),
                     note)  # fmt: skip

    return claim


def _claim_candidates(rows: Rows) -> Claim:
    """The paper's trade-off judged on its random candidates; the grid rows beside it."""
    random = {label: r for label, r in rows.items() if label.endswith(", random")}
    grid = {label: r for label, r in rows.items() if label.endswith(", grid")}
    tests = [*_trend_tests(random, "mean_tracking_error", "decreasing", True,
                           "mean tracking error (°)"),
             *_trend_tests(random, "compute_time_s", "increasing", True, "compute time (s)",
                           primary=False, timing=True)[:1]]  # fmt: skip

    def grid_trend(key: str, direction: str, what: str, suffix: str, timing: bool) -> Test:
        (t, *_) = _trend_tests(grid, key, direction, True, what, False, timing)
        return dataclasses.replace(t, name=t.name + suffix)

    tests.append(grid_trend("mean_tracking_error", "decreasing", "mean tracking error (°)",
                            " (grid, project's variant)", False))  # fmt: skip
    for r, g in zip(random, grid, strict=True):
        tests.append(Test(f"{r} − {g}, mean tracking error (°)",
                          stats.paired(values(rows, r, "mean_tracking_error"),
                                       values(rows, g, "mean_tracking_error")), False))  # fmt: skip
    tests.append(grid_trend("compute_time_s", "increasing", "compute time (s)", " (grid)", True))
    return Claim(
        "more candidates M track better (error decreases with M), at a compute cost growing "
        "with M.",
        tuple(tests),
        note="judged on the paper's random candidates (M uniform draws per decision, seeded); "
        "the evenly spaced grid, the project's default, is reported beside (not deciding): "
        "at small M the grid covers the input range evenly where random draws leave gaps. "
        "Slopes per seed against log10 M. The decision cache makes a candidate cheap "
        "(O(r) per candidate after one solve per fit), for random candidates too, so compute "
        "hardly grows with M here (the paper: 37× from M = 12 to 1200).",
    )  # fmt: skip


def _claim_iterations(rows: Rows) -> Claim:
    p, i = "PMOLOC", "ILMPC (reconstruction)"

    def its(label: str, key: str) -> np.ndarray:
        return per_seed(rows, label, iterations_to(key))

    return Claim(
        "ILMPC needs more iterations than PMOLOC to reach ε.",
        (Test(f"{p} − ILMPC, iterations to ε (first hit, 1-based; never = run length + 1)",
              stats.paired(its(p, "converged_iteration"), its(i, "converged_iteration"), "less")),
         Test(f"{p} − ILMPC, iterations to sustained ε (never = run length + 1)",
              stats.paired(its(p, "sustained_iteration"), its(i, "sustained_iteration"), "less"),
              primary=False),
         Test(f"{p} − ILMPC, mean tracking error (°)",
              stats.paired(values(rows, p, "mean_tracking_error"),
                           values(rows, i, "mean_tracking_error")), primary=False)),
        note="ILMPC is a documented reconstruction (its paper is not available).",
    )  # fmt: skip


def _claim_fig9e(rows: Rows) -> Claim:
    def first(row: Row) -> float:
        return float(np.mean([it["tracking_error"] for it in row["iterations"][:2]]))

    def last(row: Row) -> float:
        return float(np.mean([it["tracking_error"] for it in row["iterations"][-3:]]))

    label = "10 samples in 0-60°"
    return Claim(
        "poor first steps, good after online learning: the last three commands are tracked "
        "better than the first two.",
        (Test("mean error of the last three − first two iterations (°)",
              stats.paired(per_seed(rows, label, last), per_seed(rows, label, first), "less")),),
    )  # fmt: skip


#: the paper's protocol for PMOLOC runs: M random candidates per decision (seeded; Section III
#: "M candidate actions are randomly generated") and the latent variance in the expected cost
#: (eqs. 4-5 are PILCO's, whose predictive variance is the latent function's). Only on
#: PMOLOC runs: the PILCO and ILMPC configs have neither key.
PAPER = ("++controller.candidates=random", "++controller.variance=latent")
PILCO_J = "PILCO, objective J (pilco-matlab's value.m)"
PILCO_FAST = "PILCO, fast settings (not a baseline)"
SIM_A = ("actuator=A",)
SURROGATE_A = ("actuator=A", "plant=gp_surrogate")  # Section IV: the GP "true model" from D1
FIGURES: dict[str, Figure] = {
    f.id: f
    for f in [
        Figure("fig3a", "Simulation (GP surrogate of A), Table I", (("PMOLOC", ()),),
               (*SURROGATE_A, *PAPER),
               paper={"PMOLOC": {"settling_time_s": 1.0, "overshoot_pct": 2.4}},
               claim=_claim_fig3a),
        Figure("fig3b", "Effect of the cost width σc", tuple(
            (f"σc={s}", (f"controller.sigma_c={s}",)) for s in (0.01, 0.05, 0.1, 0.3, 1.0)),
            (*SURROGATE_A, *PAPER), claim=_claim_sigma),
        Figure("fig3c", "Effect of the virtual-action gain λ", tuple(
            (f"λ={g}", (f"controller.error_gain={g}",)) for g in (0.01, 0.1, 0.3)),
            (*SURROGATE_A, *PAPER), claim=_claim_lambda),
        Figure("fig5", "Actuators A, B, C (Fig. 5d/e/f)", (
            ("A", ("actuator=A",)), ("B", ("actuator=B",)), ("C", ("actuator=C",))), PAPER,
            paper={"A": {"rise_time_s": 0.1, "settling_time_s": 1.5, "overshoot_pct": 4.5},
                   "B": {"rise_time_s": 0.1, "settling_time_s": 2.0, "overshoot_pct": 5.0},
                   "C": {"rise_time_s": 0.1, "settling_time_s": 1.5, "overshoot_pct": 0.2}},
            layout="panels", claim=_claim_all_converge),
        Figure("fig6", "Three fabricated units of design A", tuple(
            (f"unit {u}", (f"plant.unit={u}",)) for u in (0, 1, 2)), (*SIM_A, *PAPER),
            claim=_claim_all_converge),
        Figure("fig7", "Varying reference on actuator C", (("C varying", ()),),
               ("actuator=C", "reference=varying", *PAPER), claim=_claim_fig7),
        Figure("fig8", "Actuator A blocked at 30°", (("blocked at 30°", ()),),
               ("actuator=A", "plant.block_angle=30", "reference=steps",
                "reference.values=[50,70,50,70,50,70]", *PAPER), claim=_claim_fig8,
               plot={"pressure": True, "blocked_above": 30.0}),
        # PILCO at pilco-matlab's settings, as the paper ran it, decides (conf/controller/
        # pilco.yaml); beside it, pilco-matlab's own objective J (the default minimises
        # -log(H - J), the same minimisers) and controller=pilco_fast (10 evaluations per
        # search, much weaker).
        Figure("fig9a", "PMOLOC vs PILCO", (("PMOLOC", ("controller=pmoloc", *PAPER)),
                                           ("PILCO", ("controller=pilco",)),
                                           (PILCO_J, ("controller=pilco",
                                                      "controller.objective=linear")),
                                           (PILCO_FAST, ("controller=pilco_fast",))),
               SIM_A,
               paper={"PMOLOC": {"mean_tracking_error": 3.59, "compute_time_s": 2.61},
                      "PILCO": {"mean_tracking_error": 10.18, "compute_time_s": 32.96}},
               claim=_claim_better("PMOLOC", "PILCO", extra=(PILCO_J, PILCO_FAST), note=(
                   "The comparison uses PILCO at pilco-matlab's settings (controller=pilco: "
                   "minimize.m's 75 line searches per reference step, a 10 x 10 grid of centres "
                   "with lengthscale 0.15, train.m's 300 iterations per fit with hypCurb on the "
                   "full NLML, no binding noise floor), minimising -log(H - J), which has J's "
                   "minimisers and keeps a gradient where J saturates at H. The row 'objective "
                   "J' minimises J itself, as pilco-matlab does; 'fast settings' is "
                   "controller=pilco_fast (10 evaluations per search), never the baseline."))),
        # The paper's random candidates decide; the grid rows are the project's variant.
        Figure("fig9b", "Number of candidate actions M", tuple(
            (f"M={m}, {kind}", (f"controller.num_candidates={m}",
                                f"++controller.candidates={kind}"))
            for kind in ("random", "grid") for m in (12, 120, 1200)),
            (*SIM_A, "++controller.variance=latent"),
            paper={"M=12, random": {"mean_tracking_error": 10.09, "compute_time_s": 0.65},
                   "M=120, random": {"mean_tracking_error": 3.59, "compute_time_s": 2.61},
                   "M=1200, random": {"mean_tracking_error": 2.42, "compute_time_s": 24.47}},
            claim=_claim_candidates),
        Figure("fig9c", "PMOLOC vs ILMPC", (("PMOLOC", ("controller=pmoloc", *PAPER)),
                                           ("ILMPC (reconstruction)", ("controller=ilmpc",))),
               SIM_A, claim=_claim_iterations),
        Figure("fig9d", "Saturating vs quadratic cost", (
            ("saturating", ("controller=pmoloc",)), ("quadratic", ("controller=pmoloc_quadratic",))),
            (*SIM_A, *PAPER), claim=_claim_better("saturating", "quadratic")),
        Figure("fig9e", "Online learning from 10 samples in 0-60°", (
            ("10 samples in 0-60°", ("loop.num_init_samples=10", "loop.init_high=70")),),
            ("actuator=A", "reference.num_steps=8", *PAPER), claim=_claim_fig9e),
    ]
}  # fmt: skip
