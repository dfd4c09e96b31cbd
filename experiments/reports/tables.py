"""The tables of a report: the runs over seeds (``mean ± std [95 % CI]`` of each metric, the
paper's numbers beside), convergence, the deciding tests, the tests reported beside, each
deciding test's SESOI and decider, and the power analysis."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from experiments.figures.rows import values
from experiments.figures.types import Claim, Figure, Test
from pmoloc.analysis import stats, verdicts
from pmoloc.analysis.aggregate import ci_method, describe_metric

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
#: the model's held-out one-step scores, run means (pmoloc.analysis.diagnostics); absent
#: without a model
MODEL = (
    ("model_coverage95_mean", "95 % coverage", 3),
    ("model_nlpd_mean", "NLPD (nats)", 2),
    ("model_rmse_deg_mean", "angle RMSE (°)", 2),
)


def fmt_num(x: float | None, digits: int = 2) -> str:
    """A number to ``digits`` decimals; ``–`` for a missing or non-finite one."""
    return "–" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _cell(s: stats.Summary, digits: int, n_all: int, paper: float | None = None) -> str:
    text = (
        f"{fmt_num(s.mean, digits)} ± {fmt_num(s.std, digits)} [{fmt_num(s.ci_low, digits)}, "
        f"{fmt_num(s.ci_high, digits)}]"
    )
    if s.n != n_all:
        text += f" (n = {s.n})"
    return text + (f" (paper {paper:.2f})" if paper is not None else "")


def seed_range(seeds: Sequence[int]) -> str:
    """Seeds as a range (``0-9``) when contiguous, else listed (``0,2,5``)."""
    seeds = sorted(seeds)
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])
    return ",".join(map(str, seeds))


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
                f"[{fmt_num(r.ci_low)}, {fmt_num(r.ci_high)}]",
                "–" if s.n == 0 else f"{fmt_num(s.mean, 1)} ± {fmt_num(s.std, 1)} (n = {s.n})",
            ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _test_cells(t: Test) -> list[str]:
    r = t.result
    if isinstance(r, stats.Comparison):
        return [
            f"{fmt_num(r.mean_diff, 3)} [{fmt_num(r.ci_low, 3)}, {fmt_num(r.ci_high, 3)}]",
            f"[{fmt_num(r.boot_low, 3)}, {fmt_num(r.boot_high, 3)}]",
            fmt_num(r.p_value, 3),
            f"{r.wins}/{r.losses}",
            str(r.n),
        ]
    if isinstance(r, stats.Trend):
        return [
            f"slope {fmt_num(r.mean_slope, 3)} [{fmt_num(r.ci_low, 3)}, {fmt_num(r.ci_high, 3)}]",
            f"Spearman ρ {fmt_num(r.spearman)}",
            fmt_num(r.p_value, 3),
            "–",
            str(r.n),
        ]
    if isinstance(r, verdicts.Evidence):
        return [
            f"{fmt_num(r.estimate, 3)} [{fmt_num(r.ci_low, 3)}, {fmt_num(r.ci_high, 3)}]",
            "–",
            fmt_num(r.p_value, 3),
            "–",
            str(r.n),
        ]
    return [
        f"rate {r.k}/{r.n} [{fmt_num(r.ci_low)}, {fmt_num(r.ci_high)}]",
        "–",
        "–",
        "–",
        str(r.n),
    ]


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


def fmt_p(x: float) -> str:
    """A p-value: two significant digits below 0.001, else three decimals."""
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
                    f"{fmt_num(e.estimate, 3)} [{fmt_num(e.ci_low, 3)}, {fmt_num(e.ci_high, 3)}]",
                    fmt_num(e.median, 3),
                    str(e.n),
                    f"±{e.sesoi:.3g} {p.unit}".rstrip(),
                    fmt_p(raw),
                    fmt_p(adj),
                    fmt_p(e.p_equivalence),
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
            f"| {e.name} | {e.sesoi:.3g} {p.unit} | {fmt_num(e.sd, 3)} | {e.n} | "
            f"{fmt_num(pw, 2)} | {_seeds_for(e, level)} |"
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
