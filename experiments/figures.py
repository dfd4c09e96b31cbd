"""The paper's figures as sets of runs over seeds, and their claims as statistical tests.

Each :class:`Figure` names its runs (a label and Hydra overrides on top of
``conf/config.yaml``), how many seeds its report uses, the paper's numbers, how to draw it,
and its claim: a function of the runs' summaries over seeds that returns a :class:`Claim`
whose verdict (a word of :data:`pmoloc.analysis.verdicts.WORDS`) comes from its deciding tests
(:class:`Primary`: an :class:`~pmoloc.analysis.verdicts.Evidence` with its SESOI and why, decided per
metric by :data:`DECIDERS`) through :func:`pmoloc.analysis.verdicts.decide` (one Holm family) or, for a
claim that needs every part, :func:`pmoloc.analysis.verdicts.decide_all`.
:mod:`experiments.runner` executes them.

Every run of a figure is repeated for seeds ``0..K-1`` (the one ``seed`` of the config feeds
the reference, the plant's noise and unit draw, the initial data and random candidates), and
both sides of a comparison use the same seeds: tests are paired by seed.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from pmoloc.analysis import stats, verdicts

if TYPE_CHECKING:
    from experiments.studies import Finding, Study

Row = dict  #: a run's summary.json (metrics of docs/metrics.md, per-iteration rows) + ``step_duration_s``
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
        decider: the metric's robust decider and why (:data:`DECIDERS`).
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
        primary: the deciding tests, one family: Holm over them (:func:`pmoloc.analysis.verdicts.decide`)
            or, for a claim that needs every part (``conjunction``), each part at α
            (:func:`pmoloc.analysis.verdicts.decide_all`).
        tests: tests reported beside (never deciding).
        note: what a reader should know to interpret the verdict (optional).
        paper: the paper's wording of the result the claim tests.
        conjunction: the claim holds only if every primary test holds.
        finding: a study's :class:`experiments.studies.Finding` (its verdict over conditions).
    """

    statement: str
    primary: tuple[Primary, ...] = ()
    tests: tuple[Test, ...] = ()
    note: str = ""
    paper: str = ""
    conjunction: bool = False
    finding: Finding | None = None
    also: Finding | None = (
        None  #: a study's second finding on the same runs (reported, not deciding)
    )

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


# ---------------------------------------------------------------- reading rows
def values(rows: Rows, label: str, key: str) -> np.ndarray:
    """One per-run metric of ``label`` over seeds (``None`` -> NaN)."""
    return np.array([math.nan if r.get(key) is None else float(r[key]) for r in rows[label]])


def per_seed(rows: Rows, label: str, fn: Callable[[Row], float]) -> np.ndarray:
    """``fn(row)`` of ``label`` over seeds."""
    return np.array([float(fn(r)) for r in rows[label]])


def event_times(rows: Rows, label: str, key: str) -> tuple[list[int | None], list[int]]:
    """Iterations to ``key`` (``converged_iteration``/``sustained_iteration``) of ``label``
    over seeds as censored data for :func:`pmoloc.analysis.verdicts.logrank_evidence`: the 0-based
    iteration of the event (``None``: not within the run) and each run's length."""
    return (
        [None if r.get(key) is None else int(r[key]) for r in rows[label]],
        [len(r["iterations"]) for r in rows[label]],
    )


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


# ---------------------------------------------------------------- the deciding tests
#: per metric: (smallest effect size of interest, unit, why that size)
SESOI: dict[str, tuple[float, str, str]] = {
    "error": (
        0.5,
        "°",
        "twice the simulator's angle-sensor noise (σ = 0.25°, "
        "conf/actuator/A.yaml): a smaller difference is within one measurement's noise",
    ),
    "overshoot": (
        2.0,
        "points",
        "2 points of the step: the paper's overshoots (2.4 %, 4.5 %, "
        "5 %) are told apart at that resolution, and sensor noise moves a 50° "
        "step's overshoot by far less",
    ),
    "settling": (
        0.3,
        "s",
        "three control periods of 0.1 s: settling is measured on the sample "
        "grid, and the paper gives it to 0.5 s (1, 1.5, 2 s)",
    ),
    "rate": (0.1, "", "10 points of a rate: one seed in 10, the rate's resolution"),
    "relative": (0.01, "", "1 % of the command: Algorithm 1's ε (loop.tolerance)"),
    "iterations": (1.0, "iterations", "one iteration: the unit the paper counts learning in"),
    "decision_ms": (10.0, "ms", "10 % of the 0.1 s control period a decision must fit in"),
    "model_rmse": (
        0.05,
        "°",
        "a fifth of the angle-sensor noise (σ = 0.25°), the floor of a one-step prediction's error",
    ),
}
#: per metric: the test that decides it and why that one
DECIDERS: dict[str, str] = {
    "error": "t test of the mean, median beside (an RMS over many samples: near-normal over seeds)",
    "overshoot": "sign-flip permutation test, BCa bootstrap CI, median beside (skewed, bounded "
    "below by 0)",
    "settling": "sign-flip permutation test, BCa bootstrap CI, median beside (skewed, bounded "
    "by the step's window)",
    "rate": "exact binomial test, Clopper–Pearson CI (0/1 outcomes: the exact permutation "
    "distribution of a rate is the binomial)",
    "relative": "sign-flip permutation test, BCa bootstrap CI, median beside (a worst-of-two "
    "ratio: skewed)",
    "iterations": "log-rank test of censored iterations to ε, Kaplan–Meier medians (a run that "
    "never reaches ε is censored at its length)",
    "decision_ms": "t test of the mean (wall time per decision, averaged over a run)",
    "model_rmse": "t test of the mean, median beside (an RMS over a run's transitions)",
}
_ROBUST = frozenset({"overshoot", "settling", "relative"})  #: decided by sign-flip / BCa


def magnitude(x: np.ndarray) -> float:
    """The largest finite magnitude the differences were computed from (rounding level)."""
    x = np.asarray(x, dtype=float)
    return float(np.max(np.abs(x[np.isfinite(x)]))) if np.isfinite(x).any() else 0.0


def primary(
    metric: str,
    name: str,
    d: Sequence[float],
    expect: str,
    magnitude: float | None = None,
    per: float = 1.0,
    unit: str | None = None,
    rationale: str = "",
) -> Primary:
    """A deciding test of ``metric`` (a key of :data:`SESOI`) on per-seed values ``d``.

    Args:
        d: paired differences, values minus a bound, or per-seed slopes (0 = no effect).
        magnitude: what ``d`` was computed from, for the rounding-level check.
        per: the SESOI is ``SESOI[metric] / per`` (a slope per decade or unit of a parameter
            whose swept range is ``per``).
        unit, rationale: override the metric's (a slope's unit; why ``per``).
    """
    value, base_unit, why = SESOI[metric]
    build = verdicts.signflip_evidence if metric in _ROBUST else verdicts.t_evidence
    ev = build(name, d, expect, value / per, magnitude)
    return Primary(
        ev,
        base_unit if unit is None else unit,
        why + (f"; {rationale}" if rationale else ""),
        DECIDERS[metric],
    )


def rate_primary(name: str, successes: Sequence[bool], threshold: float, expect: str) -> Primary:
    value, unit, why = SESOI["rate"]
    return Primary(
        verdicts.rate_evidence(name, successes, threshold, expect, value),
        unit,
        why,
        DECIDERS["rate"],
    )


def iterations_primary(name: str, a: tuple, b: tuple, expect: str) -> Primary:
    """Iterations to an event, ``a`` against ``b`` (:func:`event_times` of each)."""
    value, unit, why = SESOI["iterations"]
    return Primary(
        verdicts.logrank_evidence(name, *a, *b, expect, value), unit, why, DECIDERS["iterations"]
    )


def slope_primary(
    metric: str, rows: Rows, key: str, expect: str, log_x: bool, what: str
) -> Primary:
    """The per-seed least-squares slope of ``key`` over every parameter value of ``rows``
    (labels ``name=value[, ...]``), per decade (``log_x``) or per unit of the parameter; its
    SESOI is the metric's over the swept range (the slope that moves the metric by its SESOI
    from the first value to the last)."""
    labels = list(rows)
    params = [float(label.split("=")[1].split(",")[0]) for label in labels]
    grid = np.stack([values(rows, label, key) for label in labels])
    slopes, magnitude = stats.seed_slopes(params, grid, log_x=log_x)
    name = labels[0].split("=")[0]
    span = math.log10(params[-1] / params[0]) if log_x else params[-1] - params[0]
    per = f"decade of {name}" if log_x else f"unit of {name}"
    unit = f"{SESOI[metric][1]}/{'decade' if log_x else per}".replace("points/", "points per ")
    sign = "> 0" if expect == "greater" else "< 0"
    return primary(
        metric,
        f"{what}: slope per {per} over {', '.join(labels)}, {sign}",
        slopes,
        expect,
        magnitude,
        per=span,
        unit=unit,
        rationale=f"over the swept range of {name}, {params[0]:g} to {params[-1]:g}"
        + (f" ({span:g} decades)" if log_x else ""),
    )


def _beside_trend(
    rows: Rows, key: str, expect: str | None, log_x: bool, what: str, timing: bool = False
) -> list[Test]:
    """The trend of ``key`` over the figure's parameter values and each adjacent step as a
    paired comparison (where a trend holds, where it flattens), reported beside."""
    labels = list(rows)
    params = [float(label.split("=")[1].split(",")[0]) for label in labels]
    grid = np.stack([values(rows, label, key) for label in labels])
    name = labels[0].split("=")[0]
    tests = [
        Test(
            f"{what} {expect or 'trend'} with {name} over {', '.join(labels)}",
            stats.trend(params, grid, expect, log_x=log_x),
            timing=timing,
        )
    ]
    sign = {"increasing": "greater", "decreasing": "less"}.get(expect or "")
    for lo, hi in itertools.pairwise(range(len(labels))):
        tests.append(
            Test(
                f"{what}, {labels[hi]} − {labels[lo]}",
                stats.paired(grid[hi], grid[lo], sign),
                timing=timing,
            )
        )
    return tests


#: the paper's result each figure's claim tests, in the paper's terms (the reports show it
#: beside the tested claim)
PAPER_SAYS: dict[str, str] = {
    "fig3a": (
        'Table I / Fig. 3a: "At the final step command (24s∼27s) when desired tracking '
        'performance was achieved, … the settling time was 1 second and overshoot was 2.4%."'
    ),
    "fig3b": "Fig. 3b: a larger σc gives more overshoot and oscillation; σc = 0.1 was chosen.",
    "fig3c": (
        'Fig. 3c: "actual states have no overshoot but cannot achieve reference points at '
        "λ = 0.01. Meanwhile, fast response but obvious overshoot and oscillation occur at "
        'λ = 0.3."'
    ),
    "fig5": (
        'Fig. 5: "the tracking performance improved iteratively" (A), "improves gradually" '
        "(C), until the desired performance is achieved; final step: A rise 0.1 s, settle "
        "1.5 s, overshoot 4.5 %; B 0.1 s, 2 s, 5.0 %; C 0.1 s, 1.5 s, 0.2 %."
    ),
    "fig6": (
        'Fig. 6: three units of design A "controlled to follow the same reference trajectory" '
        'with the same parameters: "all three soft actuators could gradually achieve '
        'satisfactory tracking performance as online learning progressed".'
    ),
    "fig7": (
        "Fig. 7: satisfactory tracking of a varying reference (steps, sines, ramps) on actuator C."
    ),
    "fig8": "Fig. 8: blocked at 30°, the actuator still reaches both 50° and 70°.",
    "fig9a": (
        "Fig. 9a: mean tracking error 3.59° (PMOLOC) vs 10.18° (PILCO); compute 2.61 s vs 32.96 s."
    ),
    "fig9b": (
        "Fig. 9b: error 10.09°, 3.59°, 2.42° and compute 0.65 s, 2.61 s, 24.47 s at M = 12, 120, "
        "1200."
    ),
    "fig9c": "Fig. 9c: ILMPC needs more iterations than PMOLOC for a similar error.",
    "fig9d": "Fig. 9d: the saturating cost tracks better than the quadratic one.",
    "fig9e": (
        'Fig. 9e: from 10 samples in 0–60°, "the controller initially showed a poor tracking '
        "performance at starting step commands (0∼6s) … Then the tracking performance was "
        'significantly improved in the last iterations (15s∼24s)".'
    ),
}


# ---------------------------------------------------------------- the claims
#: ε of every figure's runs (``loop.tolerance``, conf/config.yaml; no figure overrides it)
TOLERANCE = 0.01


def converged_step(row: Row) -> Row | None:
    """The step where tracking has converged: the first iteration, from the run's converged
    iteration on, whose relative error is below ε (Algorithm 1's "desired tracking
    performance was achieved") and whose step is defined -- a command at least 2° from where
    the actuator was (a smaller "step" has no overshoot or settling time, and it is where a
    first hit of ε is easiest). ``None`` if the run has no such step."""
    i = row.get("converged_iteration")
    if i is None:
        return None
    for step in (row.get("iterations") or [])[int(i) :]:
        over, rel = step.get("overshoot_pct"), step.get("relative_error")
        if rel is not None and rel < TOLERANCE and over is not None and math.isfinite(over):
            return step
    return None


def step_settling(step: Row, window: float) -> float:
    """A step's settling time; one that never settles counts as its whole ``window`` (a lower
    bound of the true one); NaN for a zero-size step (no overshoot either)."""
    s, over = step.get("settling_time_s"), step.get("overshoot_pct")
    if s is not None and math.isfinite(s):
        return float(s)
    return math.nan if over is None or not math.isfinite(over) else float(window)


def at_converged_step(rows: Rows, label: str) -> tuple[np.ndarray, np.ndarray, str]:
    """Overshoot (%) and settling time (s) of each seed's converged step (NaN for a seed
    without one), and a line saying how many seeds have none, and why."""
    over, settle, never, small = [], [], 0, 0
    for row in rows[label]:
        step = converged_step(row)
        if step is None:
            never += row.get("converged_iteration") is None
            small += row.get("converged_iteration") is not None
            over.append(math.nan)
            settle.append(math.nan)
        else:
            over.append(float(step["overshoot_pct"]))
            settle.append(step_settling(step, row.get("step_duration_s", math.nan)))
    n = len(rows[label])
    missing = (
        f"{label}: {never} of {n} seeds never converged and {small} converged only on "
        "steps under 2°; they have no converged step and are left out of its tests (n "
        "counts the others)"
    )
    return np.array(over), np.array(settle), missing


FIG3A_NOISE_FREE = "PMOLOC, noise-free surrogate"


def _fig3a_parts(rows: Rows, label: str) -> tuple[Primary, Primary, str]:
    over, settle, missing = at_converged_step(rows, label)
    return (
        primary(
            "overshoot",
            f"{label}: overshoot at the converged step (%) − 5, < 0",
            over - 5.0,
            "less",
            magnitude(over),
        ),
        primary(
            "settling",
            f"{label}: settling time at the converged step (s) − 2, < 0 (never settled = its "
            "window)",
            settle - 2.0,
            "less",
            magnitude(settle),
        ),
        missing,
    )


def _claim_fig3a(rows: Rows) -> Claim:
    over, settle, missing = _fig3a_parts(rows, "PMOLOC")
    beside: list[Test] = [
        Test(
            "PMOLOC: converged (first iteration below ε)",
            stats.rate(values(rows, "PMOLOC", "converged")),
        )
    ]
    quiet = ""
    if FIG3A_NOISE_FREE in rows:
        q_over, q_settle, q_missing = _fig3a_parts(rows, FIG3A_NOISE_FREE)
        beside += [Test(q_over.evidence.name, q_over.evidence)]
        beside += [Test(q_settle.evidence.name, q_settle.evidence)]
        beside += [
            Test(
                f"{FIG3A_NOISE_FREE}: converged (first iteration below ε)",
                stats.rate(values(rows, FIG3A_NOISE_FREE, "converged")),
            )
        ]
        quiet = (
            " Beside it, the same runs on the noise-free surrogate (plant.sample=false: "
            "the GP's mean, without its sampled noise of a few degrees in transients); "
            f"{q_missing}."
        )
    final = values(rows, "PMOLOC", "overshoot_pct")
    beside.append(
        Test(
            "PMOLOC: overshoot of the final step, converged or not (%) − 5 (the former reading)",
            verdicts.signflip_evidence(
                "overshoot of the final step − 5", final - 5.0, "less", SESOI["overshoot"][0]
            ),
        )
    )
    return Claim(
        "once tracking has converged, the step settles fast (< 2 s) with small overshoot "
        "(< 5 %); paper: 1 s, 2.4 %.",
        (over, settle),
        tuple(beside),
        note="measured on each seed's converged step: its first iteration whose relative "
        'error is below ε (the paper\'s "when desired tracking performance was achieved") '
        "and whose command is at least 2° from where the actuator was (a smaller one has no "
        f"overshoot or settling time). {missing}. A converged step is selected by its own "
        f"small error, which also bounds its transient.{quiet}",
        paper=PAPER_SAYS["fig3a"],
        conjunction=True,
    )


def _claim_sigma(rows: Rows) -> Claim:
    return Claim(
        "a larger cost width σc gives more overshoot (and oscillation); 0.1 was chosen.",
        (slope_primary("overshoot", rows, "overshoot_pct", "greater", True, "overshoot (%)"),),
        (
            *_beside_trend(rows, "overshoot_pct", "increasing", True, "overshoot (%)"),
            *_beside_trend(
                rows, "mean_tracking_error", "increasing", True, "mean tracking error (°)"
            )[:1],
        ),
        note="slopes per seed against log10 σc.",
        paper=PAPER_SAYS["fig3b"],
    )


def iteration_values(row: Row, key: str) -> np.ndarray:
    """``key`` of each iteration of a run (``None`` or missing -> NaN)."""
    its = row.get("iterations") or []
    return np.array([math.nan if it.get(key) is None else float(it[key]) for it in its])


def run_mean(row: Row, key: str) -> float:
    """The mean of ``key`` over a run's iterations that define it (NaN if none does)."""
    x = iteration_values(row, key)
    x = x[np.isfinite(x)]
    return float(np.mean(x)) if x.size else math.nan


def below_sesoi_primary(metric: str, name: str, x: Sequence[float]) -> Primary:
    """A deciding test that a metric is below its own SESOI ("no overshoot": within the
    smallest overshoot of interest of none). Shown below the SESOI *is* the equivalence
    statement (the upper half of a TOST against 0; the lower half holds by itself for a
    metric bounded below by 0), so no second TOST band is put around the bound: a mean
    overshoot shown inside (0, 2) points counts for the claim, not as negligible."""
    x = np.asarray(x, dtype=float)
    value = SESOI[metric][0]
    p = primary(metric, name, x - value, "less", magnitude(x))
    ev = dataclasses.replace(
        p.evidence,
        p_equivalence=math.nan,
        test=p.evidence.test + "; the bound is the SESOI: no TOST band around it",
    )
    return dataclasses.replace(p, evidence=ev)


def _claim_lambda(rows: Rows) -> Claim:
    lo, mid, _ = rows
    a = per_seed(rows, lo, lambda r: run_mean(r, "steady_state_error"))
    b = per_seed(rows, mid, lambda r: run_mean(r, "steady_state_error"))
    over_lo = per_seed(rows, lo, lambda r: run_mean(r, "overshoot_pct"))
    fa, fb = values(rows, lo, "final_tracking_error"), values(rows, mid, "final_tracking_error")
    return Claim(
        "λ = 0.01 has no overshoot (< 2 points) but cannot achieve the reference (a larger "
        "steady-state error than λ = 0.1), and a larger λ overshoots more.",
        (
            primary(
                "error",
                f"mean steady-state tracking error (°, last 1 s of each step), {lo} − {mid}, > 0",
                a - b,
                "greater",
                magnitude(np.r_[a, b]),
            ),
            below_sesoi_primary(
                "overshoot", f"{lo}: mean overshoot over the run's steps (%) − 2, < 0", over_lo
            ),
            slope_primary("overshoot", rows, "overshoot_pct", "greater", False, "overshoot (%)"),
        ),
        (
            Test(
                f"final tracking error (°, RMS of the last step with its transient), {lo} − {mid}"
                " (the former reading)",
                stats.paired(fa, fb, "greater"),
            ),
            *_beside_trend(rows, "overshoot_pct", "increasing", False, "overshoot (%)"),
        ),
        note="a conjunction of the paper's three statements. \"Cannot achieve reference "
        'points" is a steady-state offset: the mean |r − θ| over the last second of each step '
        "(mean_steady_state_error's per-iteration values, averaged over the run), not the RMS "
        'of a step with its transient. "No overshoot" at λ = 0.01 is the run\'s mean '
        "overshoot over its steps shown below 2 points (the overshoot SESOI); the slope "
        "part is on the final step's overshoot.",
        paper=PAPER_SAYS["fig3c"],
        conjunction=True,
    )


NO_LEARNING = ", no learning"  #: the suffix of a run's frozen-model arm (loop.learn=false)


def learning_change(row: Row, first: int, last: int) -> float:
    """A run's change in tracking error over iterations: the mean error of its last ``last``
    iterations minus that of its first ``first`` (°; < 0: it improved)."""
    e = iteration_values(row, "tracking_error")
    if e.size < max(first, last):
        return math.nan
    return float(np.mean(e[-last:]) - np.mean(e[:first]))


def learning_effect(
    rows: Rows, label: str, first: int, last: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per seed: the learning run's change over iterations, the frozen run's (the same seed,
    ``label`` + :data:`NO_LEARNING`), and the learning effect, their difference (°)."""
    frozen = label + NO_LEARNING
    learn = per_seed(rows, label, lambda r: learning_change(r, first, last))
    still = per_seed(rows, frozen, lambda r: learning_change(r, first, last))
    return learn, still, learn - still


def _claim_learning(paper: str, what: str, first: int, last: int) -> Callable[[Rows], Claim]:
    """Every design/unit learns: per seed, (the error of its last iterations − its first)
    with learning minus the same without (the model frozen after the initial data), < 0,
    each one a part of a conjunction."""

    def claim(rows: Rows) -> Claim:
        labels = [label for label in rows if not label.endswith(NO_LEARNING)]
        parts, beside = [], []
        for label in labels:
            learn, still, effect = learning_effect(rows, label, first, last)
            parts.append(
                primary(
                    "error",
                    f"{label}: learning effect on the tracking error (°): (last {last} − first "
                    f"{first} iterations) with learning − without, < 0",
                    effect,
                    "less",
                    magnitude(np.r_[learn, still]),
                )
            )
            frozen = label + NO_LEARNING
            beside += [
                Test(
                    f"{label}: last {last} − first {first} iterations, tracking error (°), "
                    "with learning",
                    stats.paired(learn, np.zeros_like(learn), "less"),
                ),
                Test(
                    f"{label}: last {last} − first {first} iterations, tracking error (°), "
                    "model frozen",
                    stats.paired(still, np.zeros_like(still)),
                ),
                Test(
                    f"{label}: converged (first iteration below ε, the paper's rule)",
                    stats.rate(values(rows, label, "converged")),
                ),
                Test(
                    f"{frozen}: converged (first iteration below ε)",
                    stats.rate(values(rows, frozen, "converged")),
                ),
            ]
        return Claim(
            f"every {what} improves by online learning: its tracking error falls more over the "
            "iterations with learning than with the model frozen after the initial data.",
            tuple(parts),
            tuple(beside),
            note=f"a conjunction: every {what} must learn. All runs follow one fixed reference "
            f"(the same for every {what} and seed), {FIXED_NOTE}; the first {first} and the "
            f"last {last} iterations are the same targets in the same order. The no-learning "
            "arm is the same run (the same seed: the same initial data and plant noise) with "
            "loop.learn=false: the GP fitted on the initial data acts to the end, never "
            "refitted; the virtual action still integrates the error in both arms, so the "
            "difference is what learning adds. The paper's first-hit convergence (first "
            "iteration below ε) is reported beside, deciding nothing.",
            paper=paper,
            conjunction=True,
        )

    return claim


def _claim_fig7(rows: Rows) -> Claim:
    err = values(rows, "C varying", "mean_tracking_error")
    return Claim(
        "satisfactory tracking of steps, sines and ramps (mean error < 5°).",
        (primary("error", "mean tracking error (°) − 5, < 0", err - 5.0, "less", magnitude(err)),),
        paper=PAPER_SAYS["fig7"],
    )


def _claim_fig8(rows: Rows) -> Claim:
    def worst_last_two(row: Row) -> float:
        return max(it["relative_error"] for it in row["iterations"][-2:])

    worst = per_seed(rows, "blocked at 30°", worst_last_two)
    return Claim(
        "the blocked actuator reaches both 50° and 70° (relative error < 5 % on the last two "
        "commands).",
        (
            primary(
                "relative",
                "worst relative error of the last two commands − 0.05, < 0",
                worst - 0.05,
                "less",
                magnitude(worst),
            ),
        ),
        paper=PAPER_SAYS["fig8"],
    )


def _claim_better(a: str, b: str, extra: Sequence[str] = (), note: str = "", paper: str = ""):
    def claim(rows: Rows) -> Claim:
        def diff(x: str, key: str) -> Test:
            timing = key == "compute_time_s"
            what = "compute time (s)" if timing else "mean tracking error (°)"
            return Test(
                f"{x} − {b}, {what}",
                stats.paired(
                    values(rows, x, key), values(rows, b, key), "less" if x == a else None
                ),
                timing=timing,
            )

        ea, eb = values(rows, a, "mean_tracking_error"), values(rows, b, "mean_tracking_error")
        deciding = primary(
            "error",
            f"{a} − {b}, mean tracking error (°), < 0",
            ea - eb,
            "less",
            magnitude(np.r_[ea, eb]),
        )
        tests = [diff(a, "compute_time_s"), *(diff(x, "mean_tracking_error") for x in extra)]
        return Claim(
            f"{a} tracks better than {b} (lower mean tracking error).",
            (deciding,),
            tuple(tests),
            note,
            paper,
        )

    return claim


def _claim_candidates(rows: Rows) -> Claim:
    """The paper's trade-off judged on its random candidates; the grid rows beside it."""
    random = {label: r for label, r in rows.items() if label.endswith(", random")}
    grid = {label: r for label, r in rows.items() if label.endswith(", grid")}
    tests = [
        *_beside_trend(
            random, "mean_tracking_error", "decreasing", True, "mean tracking error (°)"
        ),
        *_beside_trend(
            random, "compute_time_s", "increasing", True, "compute time (s)", timing=True
        )[:1],
    ]

    def grid_trend(key: str, direction: str, what: str, suffix: str, timing: bool) -> Test:
        (t, *_) = _beside_trend(grid, key, direction, True, what, timing)
        return dataclasses.replace(t, name=t.name + suffix)

    tests.append(
        grid_trend(
            "mean_tracking_error",
            "decreasing",
            "mean tracking error (°)",
            " (grid, project's variant)",
            False,
        )
    )
    for r, g in zip(random, grid, strict=True):
        tests.append(
            Test(
                f"{r} − {g}, mean tracking error (°)",
                stats.paired(
                    values(rows, r, "mean_tracking_error"), values(rows, g, "mean_tracking_error")
                ),
            )
        )
    tests.append(grid_trend("compute_time_s", "increasing", "compute time (s)", " (grid)", True))
    return Claim(
        "more candidates M track better (error decreases with M), at a compute cost growing "
        "with M.",
        (
            slope_primary(
                "error", random, "mean_tracking_error", "less", True, "mean tracking error (°)"
            ),
        ),
        tuple(tests),
        note="judged on the paper's random candidates (M uniform draws per decision, seeded); "
        "the evenly spaced grid, the project's default, is reported beside (not deciding): "
        "at small M the grid covers the input range evenly where random draws leave gaps. "
        "Slopes per seed against log10 M. The decision cache makes a candidate cheap "
        "(O(r) per candidate after one solve per fit), for random candidates too, so compute "
        "hardly grows with M here (the paper: 37× from M = 12 to 1200).",
        paper=PAPER_SAYS["fig9b"],
    )


def _claim_iterations(rows: Rows) -> Claim:
    p, i = "PMOLOC", "ILMPC (reconstruction)"
    return Claim(
        "ILMPC needs more iterations than PMOLOC to reach ε.",
        (
            iterations_primary(
                f"{p} − ILMPC, iterations to ε (first hit), < 0",
                event_times(rows, p, "converged_iteration"),
                event_times(rows, i, "converged_iteration"),
                "less",
            ),
        ),
        (
            Test(
                f"{p} − ILMPC, iterations to sustained ε (log-rank)",
                verdicts.logrank_evidence(
                    f"{p} − ILMPC, iterations to sustained ε",
                    *event_times(rows, p, "sustained_iteration"),
                    *event_times(rows, i, "sustained_iteration"),
                    "less",
                    SESOI["iterations"][0],
                ),
            ),
            Test(
                f"{p} − ILMPC, mean tracking error (°)",
                stats.paired(
                    values(rows, p, "mean_tracking_error"), values(rows, i, "mean_tracking_error")
                ),
            ),
        ),
        note="ILMPC is a documented reconstruction (its paper is not available). A run that "
        "never reaches ε is censored at its length (never counted as length + 1).",
        paper=PAPER_SAYS["fig9c"],
    )


FIG9E = "10 samples in 0-60°"


def _claim_fig9e(rows: Rows) -> Claim:
    def first(row: Row) -> float:
        return float(np.mean(iteration_values(row, "tracking_error")[:2]))

    def last(row: Row) -> float:
        return float(np.mean(iteration_values(row, "tracking_error")[-2:]))

    lo, fi = per_seed(rows, FIG9E, last), per_seed(rows, FIG9E, first)
    beside: list[Test] = []
    if FIG9E + NO_LEARNING in rows:
        learn, still, effect = learning_effect(rows, FIG9E, 2, 2)
        beside = [
            Test(
                "learning effect on the tracking error (°): (last 2 − first 2) with learning "
                "− without",
                verdicts.t_evidence(
                    "learning effect", effect, "less", SESOI["error"][0], magnitude(learn)
                ),
            ),
            Test(
                "last 2 − first 2 iterations, tracking error (°), model frozen",
                stats.paired(still, np.zeros_like(still)),
            ),
        ]
    return Claim(
        "poor first steps, good after online learning: the last two commands are tracked "
        "better than the first two (the same targets).",
        (
            primary(
                "error",
                "mean error of the last two − first two iterations (°), < 0",
                lo - fi,
                "less",
                magnitude(np.r_[lo, fi]),
            ),
        ),
        tuple(beside),
        note=f"on a fixed reference, {FIG9E_TARGETS[0]:g}° and {FIG9E_TARGETS[1]:g}° "
        f"alternating ({len(FIG9E_STEPS)} steps of 3 s, the paper's 24 s), both beyond the "
        "initial data's 0-60°: the first two and the last two commands are the same targets, "
        "so first-vs-last measures learning, not which commands a random reference drew "
        "first. Beside, the same runs with the model frozen after the 10 samples "
        "(loop.learn=false): what the virtual action alone achieves.",
        paper=PAPER_SAYS["fig9e"],
    )


#: fig5/fig6's one reference: five targets spread over the range every design reaches (A's
#: 0-130°: 127° at 120 kPa; B, C reach 160°), small and large steps up and down, run twice
#: so that the last pass repeats the first's targets in order
FIXED_PASS = (20.0, 95.0, 50.0, 110.0, 70.0)
FIXED_STEPS = FIXED_PASS * 2
FIXED_NOTE = (
    f"{', '.join(f'{v:g}' for v in FIXED_PASS)}° twice (10 steps of 3 s; the paper does "
    "not give its targets: a fixed set spread over the range all three designs reach)"
)
#: fig9e's reference: two targets beyond the initial data's range, alternating
FIG9E_TARGETS = (110.0, 80.0)
FIG9E_STEPS = FIG9E_TARGETS * 4


def steps_reference(steps: Sequence[float]) -> tuple[str, str]:
    """The overrides of a fixed step reference (conf/reference/steps.yaml)."""
    return ("reference=steps", f"reference.values=[{','.join(f'{v:g}' for v in steps)}]")


FROZEN = ("loop.learn=false",)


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
        Figure(
            "fig3a",
            "Simulation (GP surrogate of A), Table I",
            (("PMOLOC", ()), (FIG3A_NOISE_FREE, ("plant.sample=false",))),
            (*SURROGATE_A, *PAPER),
            seeds=20,
            seeds_why="20: at 10 seeds only some runs have a converged step to measure (the "
            "rest are counted by reason); twice the seeds for as many measured steps",
            paper={"PMOLOC": {"settling_time_s": 1.0, "overshoot_pct": 2.4}},
            claim=_claim_fig3a,
        ),
        Figure(
            "fig3b",
            "Effect of the cost width σc",
            tuple((f"σc={s}", (f"controller.sigma_c={s}",)) for s in (0.01, 0.05, 0.1, 0.3, 1.0)),
            (*SURROGATE_A, *PAPER),
            claim=_claim_sigma,
        ),
        Figure(
            "fig3c",
            "Effect of the virtual-action gain λ",
            tuple((f"λ={g}", (f"controller.error_gain={g}",)) for g in (0.01, 0.1, 0.3)),
            (*SURROGATE_A, *PAPER),
            seeds=30,
            seeds_why="30: a 2-seed pilot's power analysis asked for 15 (steady-state error) and "
            "34 (the overshoot slope) for 80 % power at the SESOI; the no-overshoot part's "
            "pilot mean (+17 points over its bound) is far outside the SESOI, where no "
            "affordable n tests equivalence",
            claim=_claim_lambda,
        ),
        Figure(
            "fig5",
            "Actuators A, B, C (Fig. 5d/e/f)",
            tuple(
                (f"{d}{arm}", (f"actuator={d}", *frozen))
                for d in "ABC"
                for arm, frozen in (("", ()), (NO_LEARNING, FROZEN))
            ),
            (*steps_reference(FIXED_STEPS), *PAPER),
            paper={
                "A": {"rise_time_s": 0.1, "settling_time_s": 1.5, "overshoot_pct": 4.5},
                "B": {"rise_time_s": 0.1, "settling_time_s": 2.0, "overshoot_pct": 5.0},
                "C": {"rise_time_s": 0.1, "settling_time_s": 1.5, "overshoot_pct": 0.2},
            },
            layout="panels",
            seeds=20,
            seeds_why="20: a 2-seed pilot's power analysis asked for 11, 10 and 15 seeds "
            "(A, B, C) for 80 % power at the 0.5° SESOI",
            claim=_claim_learning(PAPER_SAYS["fig5"], "design", len(FIXED_PASS), len(FIXED_PASS)),
        ),
        Figure(
            "fig6",
            "Three fabricated units of design A",
            tuple(
                (f"unit {u}{arm}", (f"plant.unit={u}", *frozen))
                for u in (0, 1, 2)
                for arm, frozen in (("", ()), (NO_LEARNING, FROZEN))
            ),
            (*SIM_A, *steps_reference(FIXED_STEPS), *PAPER),
            seeds=34,
            seeds_why="34: a 2-seed pilot's power analysis asked for 14, 18 and 34 seeds "
            "(units 0, 1, 2) for 80 % power at the 0.5° SESOI",
            claim=_claim_learning(PAPER_SAYS["fig6"], "unit", len(FIXED_PASS), len(FIXED_PASS)),
        ),
        Figure(
            "fig7",
            "Varying reference on actuator C",
            (("C varying", ()),),
            ("actuator=C", "reference=varying", *PAPER),
            claim=_claim_fig7,
        ),
        Figure(
            "fig8",
            "Actuator A blocked at 30°",
            (("blocked at 30°", ()),),
            (
                "actuator=A",
                "plant.block_angle=30",
                "reference=steps",
                "reference.values=[50,70,50,70,50,70]",
                *PAPER,
            ),
            claim=_claim_fig8,
            plot={"pressure": True, "blocked_above": 30.0},
        ),
        # PILCO at pilco-matlab's settings, as the paper ran it, decides (conf/controller/
        # pilco.yaml); beside it, pilco-matlab's own objective J (the default minimises
        # -log(H - J), the same minimisers) and controller=pilco_fast (10 evaluations per
        # search, much weaker).
        Figure(
            "fig9a",
            "PMOLOC vs PILCO",
            (
                ("PMOLOC", ("controller=pmoloc", *PAPER)),
                ("PILCO", ("controller=pilco",)),
                (PILCO_J, ("controller=pilco", "controller.objective=linear")),
                (PILCO_FAST, ("controller=pilco_fast",)),
            ),
            SIM_A,
            paper={
                "PMOLOC": {"mean_tracking_error": 3.59, "compute_time_s": 2.61},
                "PILCO": {"mean_tracking_error": 10.18, "compute_time_s": 32.96},
            },
            claim=_claim_better(
                "PMOLOC",
                "PILCO",
                extra=(PILCO_J, PILCO_FAST),
                paper=PAPER_SAYS["fig9a"],
                note=(
                    "The comparison uses PILCO at pilco-matlab's settings (controller=pilco: "
                    "minimize.m's 75 line searches per reference step, a 10 x 10 grid of centres "
                    "with lengthscale 0.15, train.m's 300 iterations per fit with hypCurb on the "
                    "full NLML, no binding noise floor), minimising -log(H - J), which has J's "
                    "minimisers and keeps a gradient where J saturates at H. The row 'objective "
                    "J' minimises J itself, as pilco-matlab does; 'fast settings' is "
                    "controller=pilco_fast (10 evaluations per search), never the baseline."
                ),
            ),
        ),
        # The paper's random candidates decide; the grid rows are the project's variant.
        Figure(
            "fig9b",
            "Number of candidate actions M",
            tuple(
                (
                    f"M={m}, {kind}",
                    (f"controller.num_candidates={m}", f"++controller.candidates={kind}"),
                )
                for kind in ("random", "grid")
                for m in (12, 120, 1200)
            ),
            (*SIM_A, "++controller.variance=latent"),
            paper={
                "M=12, random": {"mean_tracking_error": 10.09, "compute_time_s": 0.65},
                "M=120, random": {"mean_tracking_error": 3.59, "compute_time_s": 2.61},
                "M=1200, random": {"mean_tracking_error": 2.42, "compute_time_s": 24.47},
            },
            claim=_claim_candidates,
        ),
        Figure(
            "fig9c",
            "PMOLOC vs ILMPC",
            (
                ("PMOLOC", ("controller=pmoloc", *PAPER)),
                ("ILMPC (reconstruction)", ("controller=ilmpc",)),
            ),
            SIM_A,
            claim=_claim_iterations,
        ),
        Figure(
            "fig9d",
            "Saturating vs quadratic cost",
            (
                ("saturating", ("controller=pmoloc",)),
                ("quadratic", ("controller=pmoloc_quadratic",)),
            ),
            (*SIM_A, *PAPER),
            claim=_claim_better(
                "saturating",
                "quadratic",
                note=(
                    "for one-step decisions with the same predictive variance for every candidate, "
                    "both expected costs rank candidates by |μ − r|: the two controllers then "
                    "decide alike by construction, and a null result is the method's, not noise."
                ),
                paper=PAPER_SAYS["fig9d"],
            ),
        ),
        Figure(
            "fig9e",
            "Online learning from 10 samples in 0-60°",
            tuple(
                (f"{FIG9E}{arm}", ("loop.num_init_samples=10", "loop.init_high=70", *frozen))
                for arm, frozen in (("", ()), (NO_LEARNING, FROZEN))
            ),
            ("actuator=A", *steps_reference(FIG9E_STEPS), *PAPER),
            seeds=31,
            seeds_why="31: a 2-seed pilot's power analysis asked for 31 for 80 % power at the "
            "0.5° SESOI",
            claim=_claim_fig9e,
        ),
    ]
}
