"""A report's machine-readable header and summary block.

Every report starts with ``key: value`` lines (``source:`` the git tree ids of
:data:`pmoloc.tracking.provenance.CODE_DIRS` at generation, ``depends:`` the hash of its
dependency record ``<id>/depends.json``, ``seeds:``, ``generated:``, ``dirty:``, ``smoke:``);
its summary block (between the ``<!-- summary -->`` markers) is what ``summary.md`` shows of
it."""

from __future__ import annotations

import datetime as dt
import hashlib
import re
from collections.abc import Sequence
from pathlib import Path

from experiments.reports.tables import seed_range
from pmoloc.tracking.provenance import CODE_DIRS, PROJECT_ROOT, command_line, dirty_paths, tree_ids

REPORTS = PROJECT_ROOT / "reports"
SUMMARY_START, SUMMARY_END = "<!-- summary -->", "<!-- /summary -->"
DEPENDS = "depends.json"  #: a report's dependency record, in its figure directory


def provenance_lines(
    seeds: Sequence[int], wall_s: float, n_runs: int, smoke: bool, depends: str = "", hits: int = 0
) -> list[str]:
    """The header's ``key: value`` lines of a report generated now from ``seeds``."""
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


def depends_digest(text: str) -> str:
    """The hash of a dependency record's text, stated in its report's header."""
    return hashlib.sha256(text.encode()).hexdigest()[:16]
