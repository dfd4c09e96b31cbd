"""The judging sections every report has (deciding tests, SESOI and decider, power, runs
shared with other entries), the verdict line, and the verdict under the former rule beside
the new one, with what in the rule made it what it is (docs/verdicts.md)."""

from __future__ import annotations

import math

from experiments.figures.types import Claim
from experiments.reports.tables import deciding_table, power_table, sesoi_lines
from experiments.studies.table import ENTRIES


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


def judging_sections(claim: Claim, fid: str, result, what: str) -> list[str]:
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
