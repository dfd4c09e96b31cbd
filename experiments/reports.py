"""A figure's report: tables over seeds, the claim's tests and verdict, where it came from.

A study's report (:mod:`experiments.studies`) has the same header and freshness machinery; its
summary block is the finding (``**Finding (<verdict>).** <sentence>``) and its body the grid
of conditions (each condition's deciding test, estimate [95 % CI] and verdict) and a heatmap.

Every report starts with machine-readable lines (``source:`` the git tree ids of
:data:`pmoloc.tracking.provenance.CODE_DIRS` at generation, ``depends:`` the hash of its dependency
record, ``seeds:``, ``generated:``, ``dirty:``, ``smoke:``). The dependency record
``<id>/depends.json`` lists what the report's runs rest on: every run's identity
(:mod:`pmoloc.tracking.runcache`), the normalised hashes of the modules, config files and data files
those identities are made of, the code that writes the report, and the figure's definition.
:func:`check_reports` calls a report fresh when all of these hash the same in the working tree
(no Hydra composition: a few seconds for every report), names what changed when not, and checks
that the report is complete (its tables, a non-empty PNG). ``summary.md`` is rebuilt from
the reports present in its directory (the block between
``<!-- summary -->`` markers of each), so updating one figure keeps the others' entries.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as dt
import hashlib
import json
import math
import re
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from experiments.figures import FIGURES, PAPER_SAYS, Claim, Figure, Test, values
from experiments.results import FigureResult, figure_hash
from experiments.studies import ENTRIES, STUDIES
from pmoloc.analysis import stats, verdicts
from pmoloc.analysis.aggregate import ci_method, describe_metric, metric_name
from pmoloc.system import usable_cores
from pmoloc.tracking.provenance import CODE_DIRS, PROJECT_ROOT, command_line, dirty_paths, tree_ids

REPORTS = PROJECT_ROOT / "reports"
#: (metric, column title, digits) of the reproducible table; compute times have their own
COLUMNS = (
    ("mean_tracking_error", "mean err (°)", 2),
    ("final_tracking_error", "final err (°)", 2),
    ("rise_time_s", "rise (s)", 2),
    ("settling_time_s", "settle (s)", 2),
    ("overshoot_pct", "overshoot (%)", 1),
)
TIMES = (
    ("compute_time_s", "compute (s)", 2),
    ("model_time_s", "model (s)", 2),
    ("policy_time_s", "policy (s)", 2),
)
#: the model's held-out one-step scores, run means (pmoloc.analysis.diagnostics); absent without a
# model
MODEL = (
    ("model_coverage95_mean", "95 % coverage", 3),
    ("model_nlpd_mean", "NLPD (nats)", 2),
    ("model_rmse_deg_mean", "angle RMSE (°)", 2),
)
SUMMARY_START, SUMMARY_END = "<!-- summary -->", "<!-- /summary -->"
DEPENDS = "depends.json"  #: a report's dependency record, in its figure directory


def _num(x: float | None, digits: int = 2) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _cell(s: stats.Summary, digits: int, n_all: int, paper: float | None = None) -> str:
    text = (
        f"{_num(s.mean, digits)} ± {_num(s.std, digits)} [{_num(s.ci_low, digits)}, "
        f"{_num(s.ci_high, digits)}]"
    )
    if s.n != n_all:
        text += f" (n = {s.n})"
    return text + (f" (paper {paper:.2f})" if paper is not None else "")


def seed_range(seeds: Sequence[int]) -> str:
    seeds = sorted(seeds)
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    return ",".join(map(str, seeds))


# ---------------------------------------------------------------- tables
def runs_table(fig: Figure, rows: dict[str, list[dict]], keys=COLUMNS) -> str:
    """One row per run: ``mean ± std [95 % CI]`` of each metric over seeds, the paper's beside."""
    head = ["run", "n"] + [title for _, title, _ in keys]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    for label, seed_rows in rows.items():
        paper = fig.paper.get(label, {})
        cells = [label, str(len(seed_rows))]
        for key, _, digits in keys:
            s = describe_metric(key, values(rows, label, key))  # a CI inside the range
            cells.append(_cell(s, digits, len(seed_rows), paper.get(key)))
        lines.append("| " + " | ".join(cells) + " |")
    methods = {title: ci_method(key) for key, title, _ in keys}
    if set(methods.values()) != {"t"}:  # say which CI each column has (not all Student-t)
        lines += [
            "",
            "95 % CIs of the mean, inside each metric's range: "
            + "; ".join(f"{title} {method}" for title, method in methods.items())
            + " (log-normal: the "
            "modified Cox interval, positive and wider above).",
        ]
    return "\n".join(lines)


def convergence_table(rows: dict[str, list[dict]]) -> str:
    """Per run: how many seeds converged (first hit / sustained) and at which iteration."""
    lines = [
        "| run | converged (first hit) | 95 % CI | iteration (if reached) | sustained | "
        "95 % CI | iteration (if reached) |",
        "|---|---|---|---|---|---|---|",
    ]
    for label in rows:
        cells = [label]
        for key in ("converged_iteration", "sustained_iteration"):
            its = values(rows, label, key)
            r = stats.rate(np.isfinite(its))
            s = stats.describe(its)
            cells += [
                f"{r.k}/{r.n}",
                f"[{_num(r.ci_low)}, {_num(r.ci_high)}]",
                "–" if s.n == 0 else f"{_num(s.mean, 1)} ± {_num(s.std, 1)} (n = {s.n})",
            ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _test_cells(t: Test) -> list[str]:
    r = t.result
    if isinstance(r, stats.Comparison):
        return [
            f"{_num(r.mean_diff, 3)} [{_num(r.ci_low, 3)}, {_num(r.ci_high, 3)}]",
            f"[{_num(r.boot_low, 3)}, {_num(r.boot_high, 3)}]",
            _num(r.p_value, 3),
            f"{r.wins}/{r.losses}",
            str(r.n),
        ]
    if isinstance(r, stats.Trend):
        return [
            f"slope {_num(r.mean_slope, 3)} [{_num(r.ci_low, 3)}, {_num(r.ci_high, 3)}]",
            f"Spearman ρ {_num(r.spearman)}",
            _num(r.p_value, 3),
            "–",
            str(r.n),
        ]
    if isinstance(r, verdicts.Evidence):
        return [
            f"{_num(r.estimate, 3)} [{_num(r.ci_low, 3)}, {_num(r.ci_high, 3)}]",
            "–",
            _num(r.p_value, 3),
            "–",
            str(r.n),
        ]
    return [f"rate {r.k}/{r.n} [{_num(r.ci_low)}, {_num(r.ci_high)}]", "–", "–", "–", str(r.n)]


def tests_table(claim: Claim, timing: bool = False) -> str:
    """The tests reported beside the deciding ones (``timing``: only the tests of wall
    times, else all others). They decide nothing, so they carry no verdict word."""
    lines = [
        "| test | estimate [95 % CI] | bootstrap 95 % CI / ρ | p (raw) | lower/higher | n |",
        "|---|---|---|---|---|---|",
    ]
    beside = [t for t in claim.tests if t.timing == timing]
    if not beside:
        return "None."
    for t in beside:
        lines.append("| " + " | ".join([t.name, *_test_cells(t)]) + " |")
    if not timing:
        lines += [
            "",
            "p (raw): Wilcoxon signed-rank for a paired difference, the slope's t for "
            "a trend, log-rank for censored iterations; unadjusted. Lower/higher: seeds "
            "where the first side was below/above the second (or the bound).",
        ]
    return "\n".join(lines)


def _p(x: float) -> str:
    if not math.isfinite(x):
        return "–"
    return f"{x:.2g}" if x < 0.001 else f"{x:.3f}"


def deciding_table(claim: Claim) -> str:
    """The deciding tests: estimate [95 % CI], median, n, SESOI, raw / Holm-adjusted / TOST
    p and each test's part in the verdict."""
    d = claim.decision
    lines = [
        "| deciding test | estimate [95 % CI] | median | n | SESOI | p (raw) | p (Holm) | "
        "p (TOST) | part |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for p, raw, adj, role in zip(claim.primary, d.raw_p, d.adjusted_p, d.roles, strict=True):
        e = p.evidence
        lines.append(
            "| "
            + " | ".join(
                [
                    e.name,
                    f"{_num(e.estimate, 3)} [{_num(e.ci_low, 3)}, {_num(e.ci_high, 3)}]",
                    _num(e.median, 3),
                    str(e.n),
                    f"±{e.sesoi:.3g} {p.unit}".rstrip(),
                    _p(raw),
                    _p(adj),
                    _p(e.p_equivalence),
                    f"**{role}**",
                ]
            )
            + " |"
        )
    return "\n".join(lines)


def sesoi_lines(claim: Claim) -> list[str]:
    """Each deciding test's SESOI with its rationale, and its decider with why (once, for a
    study's conditions that share them)."""
    groups: dict[tuple, list] = {}
    for p in claim.primary:
        groups.setdefault((p.evidence.sesoi, p.unit, p.rationale, p.decider), []).append(p)
    out = []
    for (sesoi, unit, rationale, decider), ps in groups.items():
        who = ps[0].evidence.name if len(ps) == 1 else f"each of the {len(ps)} deciding tests"
        out.append(f"- {who}: SESOI ±{sesoi:.3g} {unit} — {rationale}. Decided by: {decider}.")
        computed = sorted({p.evidence.test for p in ps})
        out += [f"  - computed: {c}." for c in computed[:6]]
        if len(computed) > 6:
            out.append(f"  - … and {len(computed) - 6} more (the tables name them)")
    return out


def _seeds_for(e: verdicts.Evidence, alpha: float) -> str:
    kind = "signflip" if e.kind == "signflip" else "t"  # a rate: normal approximation
    try:
        return str(verdicts.seeds_needed(e.sesoi, e.sd, alpha=alpha, test=kind))
    except ValueError:
        return "–" if not (math.isfinite(e.sd) and e.sd > 0) else "> 10000"


def power_table(claim: Claim) -> list[str]:
    """Power at each test's SESOI (the pilot SD from these seeds), and the seeds for 80 %."""
    d = claim.decision
    level = (
        d.alpha if claim.conjunction or len(claim.primary) == 1 else d.alpha / len(claim.primary)
    )
    lines = [
        f"| deciding test | effect (SESOI) | pilot SD (these seeds) | n | power at n "
        f"(α = {level:.3g}) | seeds for {verdicts.POWER * 100:.0f} % power |",
        "|---|---|---|---|---|---|",
    ]
    for p, pw in zip(claim.primary, d.power, strict=True):
        e = p.evidence
        lines.append(
            f"| {e.name} | {e.sesoi:.3g} {p.unit} | {_num(e.sd, 3)} | {e.n} | "
            f"{_num(pw, 2)} | {_seeds_for(e, level)} |"
        )
    lines += [
        "",
        f"Power: of each deciding test to detect an effect of its SESOI in the claimed "
        f"direction at level {level:.3g} ("
        + ("each part of a conjunction at α" if claim.conjunction else "Holm's strictest step, α/m")
        + "), with the spread of these seeds as the "
        "pilot; seeds from `pmoloc.analysis.verdicts.seeds_needed` (a rate: its normal "
        "approximation), at least 10.",
    ]
    if d.underpowered:
        weak = [
            p.evidence.name
            for p, pw in zip(claim.primary, d.power, strict=True)
            if not pw >= verdicts.POWER
        ]
        lines += [
            "",
            f"**Underpowered**: {len(weak)} of {len(claim.primary)} deciding test(s) "
            f"have less than {verdicts.POWER * 100:.0f} % power at their SESOI ("
            + "; ".join(weak[:6])
            + ("; …" if len(weak) > 6 else "")
            + "): a verdict other than reproduced or contradicted may be the design's, "
            "not the data's.",
        ]
    return lines


def shared_lines(result) -> list[str]:
    """The runs this report shares with other entries (the same identity at every seed)."""
    shared = getattr(result, "shared", {}) or {}
    scope = getattr(result, "shared_scope", ()) or ()
    among = (
        "every figure and study"
        if set(scope) >= set(ENTRIES)
        else f"the entries generated with it ({', '.join(scope)})"
    )
    if not shared:
        return [f"No run of this report is shared with another entry (among {among})."]
    return [
        f"The same runs (one identity at every seed, computed once) are judged by other "
        f"entries too (among {among}):",
        "",
        *(f"- {label} = " + "; ".join(others) for label, others in shared.items()),
    ]


#: the verdicts of the committed reports before multiplicity control, equivalence and
#: censoring (a claim: its primary tests' 95 % CIs combined; a study: any condition's CI)
BEFORE: dict[str, str] = {
    "fig3a": "contradicted",
    "fig3b": "inconclusive",
    "fig3c": "inconclusive",
    "fig5": "inconclusive",
    "fig6": "inconclusive",
    "fig7": "reproduced",
    "fig8": "reproduced",
    "fig9a": "reproduced",
    "fig9b": "reproduced",
    "fig9c": "inconclusive",
    "fig9d": "inconclusive",
    "fig9e": "inconclusive",
    "study-cost": "inconclusive",
    "study-sigma": "inconclusive",
    "study-lambda": "contradicted",
    "study-ilmpc": "inconclusive",
    "study-small-data": "reproduced",
    "study-horizon": "reproduced",
    "study-propagation": "inconclusive",
    "study-history": "reproduced",
}


def change_reason(claim: Claim) -> str:
    """What in the verdict rule made the verdict what it is: Holm (a raw hit that does not
    survive), TOST/SESOI (an effect shown within ±SESOI), degenerate data (a test that
    decides nothing), the conjunction, censoring, mixed directions, the robust decider."""
    d = claim.decision
    evs = [p.evidence for p in claim.primary]
    why = []
    if any(not math.isfinite(e.p_value) for e in evs):
        why.append(
            "degenerate data: "
            + "; ".join(
                sorted(
                    {
                        e.test.split("decides nothing: ")[-1]
                        for e in evs
                        if "decides nothing" in e.test
                    }
                )
            )
        )
    lost = [
        raw < d.alpha <= adj and role == "open"
        for raw, adj, role in zip(d.raw_p, d.adjusted_p, d.roles, strict=True)
    ]
    if any(lost) and not claim.conjunction:
        why.append(f"Holm: {sum(lost)} test(s) with raw p < {d.alpha:g} do not survive")
    if small := sum(r in ("negligible", "equivalent") for r in d.roles):
        why.append(f"TOST/SESOI: {small} effect(s) shown within ±SESOI")
    if claim.conjunction:
        why.append("conjunction: every part must hold")
    if any(e.test.startswith("log-rank") for e in evs):
        why.append("censoring: iterations to ε by log-rank, not length + 1 in a t test")
    if d.verdict == "mixed":
        why.append("surviving results point both ways")
    if any(e.kind == "signflip" for e in evs):
        why.append("sign-flip/BCa decider for a skewed metric")
    return "; ".join(why) or "the deciding test's CI and p, unadjusted (one test)"


def verdict_line(claim: Claim) -> str:
    """``**Verdict: word.**`` with the underpowered flag."""
    flag = " (*underpowered*)" if claim.decision.underpowered else ""
    return f"**Verdict: {claim.verdict}.**{flag}"


#: what a claim's test measures now that it did not before (the paper's words operationalised
#: anew); the before → now line names it beside the verdict rule's reasons
REDESIGNED: dict[str, str] = {
    "fig3a": "measured on the step where tracking has converged, the noise-free surrogate beside",
    "fig3b": "the saturating cost ranked in log space (at σc = 0.01 far candidates no longer tie)",
    "fig3c": "steady-state error (the last second of each step), and the no-overshoot part tested",
    "fig5": "the learning effect against a no-learning arm on one fixed reference",
    "fig6": "the learning effect against a no-learning arm on one fixed reference",
    "fig9e": "a fixed reference, so first and last commands are the same targets",
    "study-sigma": "the saturating cost ranked in log space (σc = 0.01 no longer ties)",
}


def before_line(fid: str, claim: Claim) -> str:
    """The verdict under the former rule beside the new one, and why it is what it is."""
    old = BEFORE.get(fid)
    if old is None:
        return ""
    change = "unchanged" if old == claim.verdict else f"{old} → {claim.verdict}"
    why = change_reason(claim)
    if fid in REDESIGNED:
        why = f"redesigned: {REDESIGNED[fid]}; {why}"
    return f"Before → now: {change} — {why}."


# ---------------------------------------------------------------- a figure's report
def provenance_lines(
    seeds: Sequence[int], wall_s: float, n_runs: int, smoke: bool, depends: str = "", hits: int = 0
) -> list[str]:
    ids = tree_ids()
    dirty = dirty_paths(CODE_DIRS) or []
    now = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    cached = f"; {hits} of them from the run cache" if hits else ""
    return [
        "source: " + " ".join(f"{d}={ids[d]}" for d in CODE_DIRS),
        *([f"depends: {depends}"] if depends else []),
        f"seeds: {seed_range(seeds)}",
        f"generated: {now}, wall time {wall_s:.0f} s (sum over its {n_runs} runs{cached}), by "
        f"`{command_line()}`",
        "dirty: "
        + (
            "yes (" + ", ".join(dirty[:8]) + (", …" if len(dirty) > 8 else "") + ")"
            if dirty
            else "no"
        ),
        f"smoke: {'yes (a shrunken run: not a result)' if smoke else 'no'}",
    ]


def conditions_table(fig: Figure, claim: Claim) -> str:
    """A study's conditions as a grid: the deciding test's estimate [95 % CI], its Holm p and
    its part in the verdict."""
    study, found = fig.study, claim.finding
    d = found.decision
    head = [f"{study.row_name} \\ {study.col_name}", *(c for c, _ in study.cols)]
    lines = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|"]
    k = 0
    for i, (row, _) in enumerate(study.rows):
        cells = [row]
        for j in range(len(study.cols)):
            cells.append(
                f"{_num(found.estimate[i, j])} [{_num(found.ci_low[i, j])}, "
                f"{_num(found.ci_high[i, j])}] Holm p {_p(d.adjusted_p[k])} "
                f"**{d.roles[k]}**"
            )
            k += 1
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _judging(claim: Claim, fid: str, result, what: str) -> list[str]:
    """The sections every report has: deciding tests, SESOI, power, shared runs."""
    d = claim.decision
    return [
        f"### Deciding tests ({what})",
        "",
        f"Rule: {d.rule} (`pmoloc.analysis.verdicts`; the words: docs/verdicts.md).",
        "",
        deciding_table(claim),
        "",
        "### Smallest effect size of interest and decider, per test",
        "",
        *sesoi_lines(claim),
        "",
        "### Power analysis",
        "",
        *power_table(claim),
        "",
        "### Shared with other figures and studies: the same runs",
        "",
        *shared_lines(result),
        "",
    ]


def render_study(fig: Figure, result, lines: list[str]) -> str:
    """The markdown report of a finished study."""
    study, claim = fig.study, result.claim
    k = len(result.seeds)
    before = before_line(fig.id, claim)
    held = getattr(result, "confirmation", None)
    summary = [
        SUMMARY_START,
        f"**Finding ({claim.verdict}).** {claim.finding.sentence}",
        *(["", f"**Held-out confirmation: {held.word}.** {held.sentence()}"] if held else []),
        *(["", floor] if (floor := seed_floor_line(study, claim, k)) else []),
        *(["", before] if before else []),
        SUMMARY_END,
    ]
    also = []
    if claim.also is not None:
        second = Claim(study.also.claim, tuple(p for _, p in claim.also.cells), finding=claim.also)
        also = [
            f"### Also tested on the same runs: {study.also.test_name} (its own Holm family)",
            "",
            deciding_table(second),
            "",
            *power_table(second),
            "",
        ]
    return "\n".join(
        [
            f"## {fig.id}: {fig.title}",
            "",
            *(line + "  " for line in lines),
            "",
            *summary,
            "",
            f"{'Beyond the paper' if study.beyond else 'Explains'}: {study.figures}. "
            f"{study.question}",
            "",
            *(
                line
                for f in re.findall(r"fig\w+", study.figures)
                if f in PAPER_SAYS
                for line in (f"The paper: {PAPER_SAYS[f]}", "")
            ),
            *(
                (
                    "**Also tested on the same runs (reported beside, not deciding).** "
                    f"{claim.note}",
                    "",
                )
                if claim.note
                else ()
            ),
            "Verdict rule: every condition's deciding test is Holm-adjusted over the study's "
            f"{len(study.rows) * len(study.cols)} conditions (family-wise α = 0.05): *reproduced* "
            "if some condition survives on the claimed side with an effect not shown smaller "
            "than the SESOI and none against, *contradicted* the other way, *mixed* if both, "
            "*equivalent* if every condition is shown within ±SESOI, else *inconclusive*.",
            "",
            f"### Conditions: {study.test_name} — estimate [95 % CI] over seeds "
            f"{seed_range(result.seeds)} (n = {k})",
            "",
            conditions_table(fig, claim),
            "",
            *(
                line
                for a, b, same in study.identical_columns(result.rows)
                for line in (
                    f"Identical runs: “{a}” and “{b}” give the same mean tracking error in "
                    "every arm and seed of "
                    f"{'every row' if len(same) == len(study.rows) else '; '.join(same)} — "
                    "there that option changed no decision.",
                    "",
                )
            ),
            f"![{fig.id}]({fig.id}/{fig.id}.png)",
            "",
            *_judging(claim, fig.id, result, "one per condition, one Holm family"),
            *also,
            *held_out_lines(fig, result),
            *budget_lines(study, result),
            "### Tests reported beside (not deciding)",
            "",
            tests_table(claim),
            "",
            f"### Runs: mean ± std [95 % CI] over seeds {seed_range(result.seeds)} (n = {k})",
            "",
            runs_table(fig, result.rows),
            "",
            "### Compute (wall time on the generating machine; not part of the reproducible "
            "numbers)",
            "",
            runs_table(fig, result.rows, TIMES),
            "",
            f"Reproduce: `python -m experiments {fig.id} seeds={k}` (prints where it wrote).",
            "",
        ]
    )


def seed_floor_line(study, claim: Claim, n: int) -> str:
    """Below the seed floor (``MIN_SEEDS``): say so, why, and the seeds the power analysis
    asks for (the median and the largest over the deciding tests)."""
    from experiments.studies import MIN_SEEDS

    if n >= MIN_SEEDS:
        return ""
    d = claim.decision
    level = d.alpha / len(claim.primary)
    need = []
    for p in claim.primary:
        e = p.evidence
        try:
            kind = "signflip" if e.kind == "signflip" else "t"
            need.append(verdicts.seeds_needed(e.sesoi, e.sd, alpha=level, test=kind))
        except ValueError:
            continue
    asks = (
        f"; the power analysis asks for n = {int(np.median(need))} (median over the "
        f"{len(need)} deciding tests with a spread) to {max(need)} (the largest) for "
        f"{verdicts.POWER * 100:.0f} % power at the SESOI"
        if need
        else ""
    )
    why = f" ({study.cost_note})" if study.cost_note else ""
    return (
        f"**Below the {MIN_SEEDS}-seed floor: underpowered.** This study runs at n = {n} "
        f"seeds{why}{asks}. Its verdict is weaker than a {MIN_SEEDS}-seed study's: read "
        "*inconclusive* and *equivalent* conditions as undecided by this design."
    )


def held_out_lines(fig: Figure, result) -> list[str]:
    """A study's held-out confirmation: the rule, the confirmed conditions' tests at the
    fresh seeds and whether each replicates, and their runs."""
    held = getattr(result, "confirmation", None)
    if held is None:
        return []
    study = fig.study
    from experiments.studies import CONFIRM_START

    lines = [
        "### Held-out confirmation (fresh seeds)",
        "",
        "The conditions were chosen after seeing the paper's figures fail, and the exploratory "
        "verdict above is judged on the seeds that found it. So every condition whose deciding "
        "test survived Holm there (for or against the claim) is run again at seeds "
        f"{CONFIRM_START}.. (n = {len(held.seeds) or study.confirm_seeds}; never used in the "
        "exploration), and "
        "the same test judged once more, Holm over the confirmed conditions at α = 0.05. A "
        "condition replicates when its test survives again on the same side.",
        "",
        f"**{held.word.capitalize()}.** {held.sentence()}",
        "",
    ]
    if held.finding is None:
        return lines
    conf = Claim(study.claim, tuple(p for _, p in held.finding.cells), finding=held.finding)
    lines += [
        deciding_table(conf),
        "",
        *power_table(conf),
        "",
        f"Runs of the held-out stage, seeds {seed_range(held.seeds)} (n = {len(held.seeds)}):",
        "",
        runs_table(dataclasses.replace(fig, paper={}), result.held_rows),
        "",
    ]
    return lines


def budget_lines(study, result) -> list[str]:
    """The budget-scaled arms beside the fixed-budget ones: their own Holm family."""
    b = study.budget
    if b is None or result.claim is None:
        return []
    found = study.budget_finding(result.rows)
    conf = Claim(b.claim, tuple(p for _, p in found.cells), finding=found)
    return [
        "### Search budget scaled with the horizon (beside the fixed-budget grid)",
        "",
        b.what,
        "",
        f"**Scaled budget ({found.verdict}).** {found.sentence}",
        "",
        deciding_table(conf),
        "",
        *power_table(conf),
        "",
        "Each scaled arm against the fixed-budget arm of the same horizon (mean tracking "
        "error, paired by seed) is in the tests reported beside.",
        "",
    ]


def render(fig: Figure, result, lines: list[str]) -> str:
    """The markdown report of a finished figure (or study)."""
    if fig.study is not None:
        return render_study(fig, result, lines)
    claim = result.claim
    k = len(result.seeds)
    d = claim.decision
    before = before_line(fig.id, claim)
    summary = [
        SUMMARY_START,
        f"{verdict_line(claim)} Claim tested: {claim.statement}",
        *(["", f"The paper: {claim.paper}"] if claim.paper else []),
        "",
        "Decided by: "
        + "; ".join(
            f"{p.evidence.name} — {role} (p {_p(raw)}, Holm {_p(adj)})"
            for p, raw, adj, role in zip(claim.primary, d.raw_p, d.adjusted_p, d.roles, strict=True)
        )
        + ".",
        *(["", f"Seeds: {fig.seeds_why}."] if fig.seeds_why else []),
        *(["", before] if before else []),
        SUMMARY_END,
    ]
    what = "a conjunction: every part must hold" if claim.conjunction else "one Holm family"
    body = [
        f"## {fig.id}: {fig.title}",
        "",
        *(line + "  " for line in lines),
        "",
        *summary,
        "",
        *_judging(claim, fig.id, result, what),
        "### Tests reported beside (not deciding)",
        "",
        tests_table(claim),
        "",
    ]
    if claim.note:
        body += [f"Note: {claim.note}", ""]
    body += [
        f"### Runs: mean ± std [95 % CI] over seeds {seed_range(result.seeds)} (n = {k})",
        "",
        runs_table(fig, result.rows),
        "",
        "### Convergence (relative error < ε)",
        "",
        convergence_table(result.rows),
        "",
    ]
    if any(r.get(MODEL[0][0]) is not None for rs in result.rows.values() for r in rs):
        body += [
            "### Model calibration (held-out one-step predictions; a calibrated model covers 0.95)",
            "",
            runs_table(fig, result.rows, MODEL),
            "",
        ]
    body += [
        "### Compute (wall time on the generating machine: it varies from run to run and is "
        "not part of the reproducible numbers)",
        "",
        runs_table(fig, result.rows, TIMES),
        "",
    ]
    if any(t.timing for t in claim.tests):
        body += [
            "Tests of the compute times (reported, never deciding):",
            "",
            tests_table(claim, timing=True),
            "",
        ]
    body += [
        f"Reproduce: `python -m experiments {fig.id} seeds={k}` (prints where it wrote).",
        "",
        f"![{fig.id}]({fig.id}/{fig.id}.png)",
        "",
    ]
    return "\n".join(body)


def finish_figure(
    fig: Figure,
    records,
    errors: list[str],
    parent,
    out_root: Path,
    wall_s: float,
    smoke: bool,
    depends: dict | None = None,
    hits: int = 0,
    shared: dict | None = None,
    scope: tuple[str, ...] = (),
    confirmation: tuple[Figure | None, list] | None = None,
):
    """Judge, draw, write and log one figure whose runs have all ended; ``depends`` (what
    its runs rest on, :func:`experiments.results.new_depends`) goes to ``<id>/depends.json``.
    A study's ``confirmation`` is its held-out stage: the figure of the confirmed conditions
    (``None``: nothing to confirm) and its records."""
    from pmoloc.analysis.plots import heatmap_figure, seeds_figure

    order = {label: i for i, (label, _) in enumerate(fig.runs)}
    records = sorted(records, key=lambda r: (order[r.task.label], r.task.seed))
    seeds = tuple(sorted({r.task.seed for r in records}))
    rows = {label: [r.summary for r in records if r.task.label == label] for label, _ in fig.runs}
    series = {r.task.label: r.series for r in records if r.series is not None}
    result = FigureResult(
        fig,
        seeds,
        rows,
        series,
        None,
        wall_s,
        smoke,
        failed=list(errors),
        depends=depends or {},
        hits=hits,
        shared=shared or {},
        shared_scope=scope,
        walls={r.task.identity["key"]: r.wall_s for r in records if r.task.identity},
        cached_keys=frozenset(
            r.task.identity["key"] for r in records if r.cached and r.task.identity
        ),
    )
    if errors:
        print(f"\n{fig.id}: {len(errors)} run(s) failed, no report: {errors[0]}", file=sys.stderr)
        parent.end("FAILED", "; ".join(errors)[:5000])
        return result
    result.claim = fig.claim(rows)
    if fig.study is not None and confirmation is not None:
        held_fig, held = confirmation
        held_seeds = tuple(sorted({r.task.seed for r in held}))
        if held_fig is not None:
            result.held_rows = {
                label: [
                    r.summary
                    for r in sorted(held, key=lambda r: r.task.seed)
                    if r.task.label == label
                ]
                for label, _ in held_fig.runs
            }
        result.confirmation = fig.study.confirm(result.claim, result.held_rows, held_seeds)
    out_dir = out_root / fig.id
    if fig.study is not None:
        st, found = fig.study, result.claim.finding
        mpl = heatmap_figure(
            [r for r, _ in st.rows],
            [c for c, _ in st.cols],
            found.estimate,
            found.ci_low,
            found.ci_high,
            found.verdicts,
            title=f"{fig.id}: {st.title}, {len(seeds)} seeds",
            what=f"{st.test_name} [95 % CI]",
            row_name=st.row_name,
            col_name=st.col_name,
            favourable=st.favourable,
        )
    else:
        errs = {
            label: _padded([[it["tracking_error"] for it in r["iterations"]] for r in rs])
            for label, rs in rows.items()
        }
        mpl = seeds_figure(
            series,
            errs,
            title=f"{fig.title}: {len(seeds)} seeds",
            panels=fig.layout == "panels",
            **fig.plot,
        )
    mpl.savefig(out_dir / f"{fig.id}.png", dpi=110)
    mpl.savefig(out_dir / f"{fig.id}.pdf")
    digest = ""
    if depends:
        text = json.dumps(depends, indent=1, sort_keys=True) + "\n"
        (out_dir / DEPENDS).write_text(text)
        digest = depends_digest(text)
    report = render(fig, result, provenance_lines(seeds, wall_s, len(records), smoke, digest, hits))
    result.report = out_root / f"{fig.id}.md"
    result.report.write_text(report)
    _write_runs_csv(out_dir / "runs.csv", rows)
    parent.client.log_text(parent.run_id, report, f"{fig.id}.md")
    for name in (f"{fig.id}.png", f"{fig.id}.pdf"):  # where the report's image link points
        parent.log_file(out_dir / name, fig.id)
    for name in ("runs.csv", *([DEPENDS] if depends else [])):
        parent.log_file(out_dir / name)
    metrics = {}
    for label in rows:
        for key, _, _ in COLUMNS + TIMES:
            s = describe_metric(key, values(rows, label, key))  # a CI inside the range
            metrics.update(
                {
                    metric_name(label, key, f): getattr(s, f)
                    for f in ("mean", "ci_low", "ci_high")
                    if math.isfinite(getattr(s, f))
                }
            )
    parent.log_metrics(metrics)
    parent.client.set_tag(parent.run_id, "claim_verdict", result.claim.verdict)
    parent.client.set_tag(parent.run_id, "cache_hits", f"{hits} of {len(records)}")
    parent.end("FINISHED")
    return result


def _padded(rows: list[list[float]]) -> np.ndarray:
    width = max((len(r) for r in rows), default=0)
    return np.array([r + [math.nan] * (width - len(r)) for r in rows], dtype=float)


def _write_runs_csv(path: Path, rows: dict[str, list[dict]]) -> None:
    keys = [k for k, _, _ in COLUMNS + TIMES] + ["converged_iteration", "sustained_iteration"]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["label", "seed", *keys])
        for label, rs in rows.items():
            for r in rs:
                w.writerow([label, r["seed"], *("" if r.get(k) is None else r[k] for k in keys)])


# ---------------------------------------------------------------- summary.md, reports/
def parse_header(text: str) -> dict[str, str]:
    """The ``key: value`` lines of a report's header (source, seeds, generated, dirty, smoke)."""
    out = {}
    for key in ("source", "depends", "seeds", "generated", "dirty", "smoke"):
        m = re.search(rf"^{key}: (.*?)\s*$", text, re.MULTILINE)
        if m:
            out[key] = m.group(1)
    return out


def summary_block(path: Path) -> tuple[dict[str, str], str] | None:
    """A report's header fields and its summary block, or ``None`` if there is no report."""
    if not path.is_file():
        return None
    text = path.read_text()
    return parse_header(text), text.split(SUMMARY_START, 1)[-1].split(SUMMARY_END, 1)[0].strip()


WEAK = " (*underpowered*)"
_VERDICT = re.compile(r"\*\*Verdict: (\w+)\.\*\*( \(\*underpowered\*\))? Claim tested: (.*)")
_FINDING = re.compile(r"\*\*Finding \((\w+)\)\.\*\*( \(\*underpowered\*\))? (.*)")
_BEFORE = re.compile(r"^Before → now: (.*?) — (.*)\.$", re.MULTILINE)
_HELD = re.compile(r"\*\*Held-out confirmation: ([\w ]+)\.\*\*")


def write_summary(
    directory: Path,
    all_wall_s: float | None = None,
    compute_s: float | None = None,
    cached: int = 0,
    distinct: int = 0,
) -> Path:
    """Rebuild ``directory/summary.md`` from the figure reports in ``directory``.

    Args:
        directory: where the reports are.
        all_wall_s: the wall time of a run of every figure and study; ``None`` keeps the
            lines of the previous ``summary.md`` (a run of some figures only).
        compute_s: the sum of the recorded wall times of its ``distinct`` runs, each once
            (computed now or read from the run cache).
        cached: how many of the ``distinct`` runs came from the run cache. Only a run that
            computed every run (none cached) replaces the "Last full run" line; one from the
            cache states its own regeneration line beside it.
    """
    entries, table = [], ["| figure | verdict | seeds | claim tested |", "|---|---|---|---|"]
    changes = ["| entry | before | now | why |", "|---|---|---|---|"]

    def change(fid: str, block: str, now: str) -> None:
        m = _BEFORE.search(block)
        if m:
            before = BEFORE.get(fid, "?")
            changes.append(f"| [{fid}]({fid}.md) | {before} | **{now}** | {m.group(2)} |")

    for fid, fig in FIGURES.items():
        if (found := summary_block(directory / f"{fid}.md")) is None:
            continue
        head, block = found
        m = _VERDICT.search(block)
        verdict, weak, claim = (m.group(1), m.group(2) or "", m.group(3)) if m else ("?", "", "")
        table.append(
            f"| [{fid}]({fid}.md): {fig.title} | **{verdict}**{weak} | "
            f"{head.get('seeds', '?')} | {claim} |"
        )
        change(fid, block, verdict)
        entries += [f"## [{fid}]({fid}.md): {fig.title}", "", block, ""]
        for key in ("dirty", "smoke"):
            if head.get(key, "no") != "no":
                entries[-2:-2] = [f"{key}: {head[key]}", ""]
    head_row = [
        "| study | explains | verdict | held-out (seeds 1000..) | seeds | finding |",
        "|---|---|---|---|---|---|",
    ]
    studies, beyond = list(head_row), list(head_row)
    for sid, study in STUDIES.items():
        if (found := summary_block(directory / f"{sid}.md")) is None:
            continue
        head, block = found
        m = _FINDING.search(block)
        verdict, weak, sentence = (m.group(1), m.group(2) or "", m.group(3)) if m else ("?", "", "")
        change(sid, block, verdict)
        flags = "".join(
            f" (**{key}**: see its report)"
            for key in ("dirty", "smoke")
            if head.get(key, "no") != "no"
        )
        held = _HELD.search(block)
        (beyond if study.beyond else studies).append(
            f"| [{sid}]({sid}.md): {study.title} | {study.figures} | **{verdict}**{weak} | "
            f"{held.group(1) if held else '–'} | {head.get('seeds', '?')} | {sentence}{flags} |"
        )
    previous = directory / "summary.md"
    old = previous.read_text() if previous.is_file() else ""
    last_all, regen = _last_all_line(old), _line(old, "Last regeneration")
    if all_wall_s is not None and not cached:
        last_all = (
            f"Last full run (`python -m experiments all`): {all_wall_s / 60:.1f} min "
            f"wall time on {usable_cores()} cores."
        )
        regen = ""
    elif all_wall_s is not None:
        spent = (
            ""
            if compute_s is None
            else (
                f"; the runs themselves took {compute_s / 60:.1f} min of compute when they were "
                "made (the sum of their recorded wall times, each distinct run once)"
            )
        )
        regen = (
            f"Last regeneration (`python -m experiments all`): {all_wall_s / 60:.1f} min "
            f"wall time, {cached} of {distinct} distinct runs read from the run cache "
            f"(judging and writing only){spent}."
        )
    text = [
        "# Reproduced figures",
        "",
        "Every claim of the paper tested over seeds, paired by seed, on its deciding tests "
        "together (`pmoloc.analysis.verdicts`, docs/verdicts.md): Holm within each figure's set of "
        "deciding tests and within each study's conditions, a smallest effect size of "
        "interest (SESOI) with a TOST per test, and five words: *reproduced*, *contradicted*, "
        "*mixed* (surviving results both ways), *equivalent* (every effect shown within "
        "±SESOI), *inconclusive*; *underpowered* beside a verdict says some deciding test has "
        "less than 80 % power at its SESOI. Claims that need every part (fig3a, fig5, fig6) "
        "are conjunctions. Each report states the tests, the seeds and the code it came from "
        "(`python -m experiments check-reports` checks that against HEAD).",
        "",
    ]
    text += [line for x in (last_all, regen) if x for line in (x, "")]
    text += [*table, ""]
    if len(studies) > 2:
        text += [
            "## Mechanism studies",
            "",
            "Each claim that does not reproduce, tested over a grid of conditions that "
            "plausibly decide it: under which conditions does it hold? Every finding is "
            "generated from the conditions' deciding tests, Holm-adjusted over the "
            "study's conditions (the reports give the grid). The conditions were chosen "
            "after seeing the figures, so each finding is exploratory: the conditions that "
            "survive Holm are run again at fresh seeds (1000 on) and the held-out column "
            "says whether they replicate (the same test, Holm over the confirmed "
            "conditions).",
            "",
            *studies,
            "",
        ]
    if len(beyond) > 2:
        text += [
            "## Beyond the paper: its future work (Section VI-C)",
            "",
            "Multi-step decisions, uncertainty over the horizon and a model with input "
            "history, each tested as a hypothesis over plants and references, paired by "
            "seed; the verdicts read as above (*reproduced*: the hypothesis holds under "
            "some condition, after Holm over the conditions).",
            "",
            *beyond,
            "",
        ]
    if len(changes) > 2:
        text += [
            "## Verdicts before → now",
            "",
            "Before: each test's 95 % CI on its own, a claim's primary tests combined "
            "(contradicted if any, reproduced if all), a study reproduced if any "
            "condition's CI lay on the claimed side. Now: the rule above. Why: what in "
            "the new rule shaped the verdict (Holm, TOST/SESOI, degenerate data, "
            "conjunction, censoring, the robust decider).",
            "",
            *changes,
            "",
        ]
    text += entries
    out = directory / "summary.md"
    out.write_text("\n".join(text))
    return out


def _line(text: str, start: str) -> str:
    m = re.search(rf"^{re.escape(start)}.*$", text, re.MULTILINE)
    return m.group(0) if m else ""


def _last_all_line(text: str) -> str:
    m = re.search(r"^Last full run.*$", text, re.MULTILINE)
    return m.group(0) if m else ""


def regeneration(results: Sequence[Any]) -> dict[str, float | int]:
    """What a set of finished figures cost: every distinct run (by identity) once, its
    recorded wall time summed (``compute_s``), how many of them came from the run cache
    (``cached``) and how many there were (``distinct``)."""
    walls: dict[str, float] = {}
    cached: set[str] = set()
    for r in results:
        walls.update(getattr(r, "walls", {}) or {})
        cached |= set(getattr(r, "cached_keys", ()) or ())
    return {"compute_s": sum(walls.values()), "cached": len(cached), "distinct": len(walls)}


def update_reports(
    results, out_root: Path, reports: Path = REPORTS, all_wall_s: float | None = None
) -> None:
    """Copy the figures' reports and PNGs from ``out_root`` into ``reports`` and rebuild its
    ``summary.md`` (the other figures' entries are kept); with ``all_wall_s`` (a run of
    every entry) its regeneration line says what the runs cost and how many were cached."""
    reports.mkdir(parents=True, exist_ok=True)
    for r in results:
        if r.report is None:
            continue
        fid = r.figure.id
        shutil.copyfile(r.report, reports / f"{fid}.md")
        (reports / fid).mkdir(exist_ok=True)
        shutil.copyfile(out_root / fid / f"{fid}.png", reports / fid / f"{fid}.png")
        if (out_root / fid / DEPENDS).is_file():
            shutil.copyfile(out_root / fid / DEPENDS, reports / fid / DEPENDS)
    if all_wall_s is None:
        write_summary(reports)
    else:
        write_summary(reports, all_wall_s, **regeneration(results))


def depends_digest(text: str) -> str:
    """The hash of a dependency record's text, stated in its report's header."""
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _module_file(name: str, root: Path) -> str:
    from pmoloc.tracking import runcache

    path = runcache.module_path(name, root)
    return path.relative_to(root).as_posix() if path else name.replace(".", "/") + ".py"


def changed_dependencies(fid: str, dep: dict, root: Path = PROJECT_ROOT) -> list[str]:
    """What changed since a report's runs were made, from its dependency record: the modules
    (by file), config files, data files, report code or figure definition whose hash differs
    in the tree at ``root``, and the library versions that differ from this environment's;
    empty if every run it rests on has the same identity."""
    from pmoloc.tracking import runcache

    if dep.get("format") != runcache.FORMAT:
        return [
            f"its dependency record is of format {dep.get('format')!r}, not {runcache.FORMAT!r}"
        ]
    out = []
    if dep.get("figure") != figure_hash(ENTRIES[fid]):
        out.append(f"the runs of {fid} (experiments/figures.py or studies.py)")
    for key in ("modules", "code"):
        for name, h in sorted(dep.get(key, {}).items()):
            try:
                now = runcache.module_hash(name, root)
            except (ValueError, OSError, SyntaxError):
                now = "missing"
            if now != h:
                out.append(_module_file(name, root))
    out += [
        rel for rel, h in sorted(dep.get("conf", {}).items()) if runcache.conf_hash(rel, root) != h
    ]
    out += [
        rel for rel, h in sorted(dep.get("data", {}).items()) if runcache.file_hash(rel, root) != h
    ]
    now = runcache.environment()
    out += [
        f"{lib} {v} -> {now.get(lib, 'absent')}"
        for lib, v in sorted(dep.get("environment", {}).items())
        if now.get(lib, "absent") != v
    ]
    return sorted(set(out), key=out.index)


def _seed_count(seeds: str) -> int:
    """How many seeds a header's ``seeds:`` names (``0-9``: 10; ``0,2,5``: 3)."""
    n = 0
    for part in filter(None, seeds.split(",")):
        lo, _, hi = part.partition("-")
        try:
            n += int(hi or lo) - int(lo) + 1
        except ValueError:
            return 0
    return n


def report_problems(fid: str, text: str, reports: Path) -> list[str]:
    """What is missing from a report: its title, summary block, a row per run in its runs
    table (with its seed count), a study's conditions grid, a non-empty PNG."""
    fig = ENTRIES[fid]
    problems = []
    if not re.search(rf"^## {re.escape(fid)}: ", text, re.MULTILINE):
        problems.append("no title")
    block = text.split(SUMMARY_START, 1)[-1].split(SUMMARY_END, 1)
    if SUMMARY_START not in text or len(block) < 2 or not block[0].strip():
        problems.append("no summary block")
    seeds = parse_header(text).get("seeds", "")
    n_seeds = _seed_count(seeds)
    runs = text.split("### Runs", 1)[-1].split("###", 1)[0] if "### Runs" in text else ""
    cells = {}
    for line in runs.splitlines():
        parts = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(parts) > 2:
            cells[parts[0]] = parts
    for label, _ in fig.runs:
        row = cells.get(label)
        if row is None:
            problems.append(f"no row for run {label!r} in its runs table")
            break
        if row[1] != str(n_seeds):
            problems.append(f"run {label!r} has n = {row[1]}, the header states {n_seeds} seeds")
            break
    if fig.study is not None:
        grid = (
            text.split("### Conditions", 1)[-1].split("###", 1)[0]
            if "### Conditions" in text
            else ""
        )
        for label, _ in fig.study.rows:
            if not re.search(rf"^\| {re.escape(label)} \|", grid, re.MULTILINE):
                problems.append(f"no row {label!r} in its conditions grid")
                break
    png = reports / fid / f"{fid}.png"
    try:
        with open(png, "rb") as f:
            head = f.read(8)
        if head != b"\x89PNG\r\n\x1a\n" or png.stat().st_size < 1000:
            problems.append(f"{fid}/{fid}.png is empty or not a PNG")
    except OSError:
        problems.append(f"no {fid}/{fid}.png")
    return problems


def check_reports(
    reports: Path = REPORTS, root: Path = PROJECT_ROOT, ids: Sequence[str] | None = None
) -> list[tuple[str, str]]:
    """``(figure or study id, why)`` for every report in ``reports`` that does not describe
    the code in the tree at ``root``, is incomplete, or is marked dirty or smoke.

    A report is fresh when every run it rests on has the same identity now: its dependency
    record's hashes (modules, config files, data files, report code, figure definition) all
    match (:func:`changed_dependencies`); a stale one names what changed."""
    stale = []
    for fid in ids or ENTRIES:
        path = reports / f"{fid}.md"
        if not path.is_file():
            stale.append((fid, "no report"))
            continue
        text = path.read_text()
        h = parse_header(text)
        if problems := report_problems(fid, text, reports):
            stale.append((fid, "incomplete: " + "; ".join(problems)))
            continue
        dep_path = reports / fid / DEPENDS
        try:
            dep_text = dep_path.read_text()
            dep = json.loads(dep_text)
        except (OSError, ValueError):
            stale.append((fid, f"no dependency record ({fid}/{DEPENDS}): regenerate it"))
            continue
        if h.get("depends") != depends_digest(dep_text):
            stale.append((fid, f"{fid}/{DEPENDS} is not the record of this report"))
        elif changed := changed_dependencies(fid, dep, root):
            more = f" (and {len(changed) - 4} more)" if len(changed) > 4 else ""
            stale.append((fid, "changed since: " + ", ".join(changed[:4]) + more))
        elif dep.get("seeds") != ENTRIES[fid].seeds:
            stale.append((fid, f"{dep.get('seeds')} seeds, the figure states {ENTRIES[fid].seeds}"))
        elif dep.get("overrides"):
            stale.append((fid, "generated with overrides " + " ".join(dep["overrides"])))
        elif h.get("dirty", "yes") != "no":
            stale.append((fid, "generated with uncommitted changes"))
        elif h.get("smoke", "no") != "no":
            stale.append((fid, "a smoke run"))
    return stale


def summary_of_results(results: Sequence[Any]) -> str:
    """One line per figure for the console."""
    lines = []
    for r in results:
        verdict = "FAILED" if r.claim is None else r.claim.verdict
        lines.append(f"  {r.figure.id:6} {verdict:13} {r.figure.title} ({len(r.seeds)} seeds)")
    return "\n".join(lines)
