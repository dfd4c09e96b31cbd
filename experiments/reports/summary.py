"""``summary.md``, rebuilt from the reports present in its directory (the summary block of
each), so updating one figure keeps the others' entries; copying finished reports into
``reports/`` (:func:`update_reports`), what a regeneration cost, and the console's lines."""

from __future__ import annotations

import re
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from experiments.figures.table import FIGURES
from experiments.reports.header import DEPENDS, REPORTS, summary_block
from experiments.reports.judging import BEFORE
from experiments.studies.table import STUDIES
from pmoloc.system import usable_cores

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


def summary_of_results(results: Sequence[Any]) -> str:
    """One line per figure for the console."""
    lines = []
    for r in results:
        verdict = "FAILED" if r.claim is None else r.claim.verdict
        lines.append(f"  {r.figure.id:6} {verdict:13} {r.figure.title} ({len(r.seeds)} seeds)")
    return "\n".join(lines)
