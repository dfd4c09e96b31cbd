"""A figure's report: its verdict and the paper's words, the judging sections, the tests
reported beside, the runs over seeds, convergence, the model's calibration and the compute
times; a study's report is :func:`experiments.reports.study.render_study`."""

from __future__ import annotations

from experiments.figures.types import Figure
from experiments.reports.header import SUMMARY_END, SUMMARY_START
from experiments.reports.judging import before_line, judging_sections, verdict_line
from experiments.reports.study import render_study
from experiments.reports.tables import (
    MODEL,
    TIMES,
    convergence_table,
    fmt_p,
    runs_table,
    seed_range,
    tests_table,
)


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
            f"{p.evidence.name} — {role} (p {fmt_p(raw)}, Holm {fmt_p(adj)})"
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
        *judging_sections(claim, fig.id, result, what),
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
