"""A study's report: its finding and held-out confirmation, the grid of conditions (each
condition's deciding test, estimate [95 % CI] and part in the verdict), the second claim and
the budget-scaled arms judged on the same runs, the seed floor, and the tables of its runs."""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from experiments.figures.protocol import PAPER_SAYS
from experiments.figures.types import Claim, Figure
from experiments.reports.header import SUMMARY_END, SUMMARY_START
from experiments.reports.judging import before_line, judging_sections
from experiments.reports.tables import (
    TIMES,
    deciding_table,
    fmt_num,
    fmt_p,
    power_table,
    runs_table,
    seed_range,
    tests_table,
)
from experiments.studies.confirmation import CONFIRM_START, MIN_SEEDS
from pmoloc.analysis import verdicts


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
                f"{fmt_num(found.estimate[i, j])} [{fmt_num(found.ci_low[i, j])}, "
                f"{fmt_num(found.ci_high[i, j])}] Holm p {fmt_p(d.adjusted_p[k])} "
                f"**{d.roles[k]}**"
            )
            k += 1
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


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
            *judging_sections(claim, fig.id, result, "one per condition, one Holm family"),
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
