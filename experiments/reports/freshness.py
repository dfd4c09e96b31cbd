"""``python -m experiments check-reports``: is each committed report what its runs' code gives?

A report's dependency record ``<id>/depends.json`` lists what its runs rest on: every run's
identity (:mod:`pmoloc.tracking.runcache`), the normalised hashes of the modules, config files
and data files those identities are made of, the code that writes the report, and the
figure's definition. :func:`check_reports` calls a report fresh when all of these hash the
same in the working tree (no Hydra composition: a few seconds for every report), names what
changed when not, and checks that the report is complete (its tables, a non-empty PNG).
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path

from experiments.reports.header import (
    DEPENDS,
    REPORTS,
    SUMMARY_END,
    SUMMARY_START,
    depends_digest,
    parse_header,
)
from experiments.results import figure_hash
from experiments.studies.table import ENTRIES
from pmoloc.tracking.provenance import PROJECT_ROOT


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
        out.append(f"the runs of {fid} (experiments/figures/ or experiments/studies/)")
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
