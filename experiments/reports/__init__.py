"""The reports of figures and studies: tables over seeds, the claim's tests and verdict, and
where the report came from.

A figure's report (:mod:`~experiments.reports.figure`) and a study's
(:mod:`~experiments.reports.study`: its summary block is the finding,
``**Finding (<verdict>).** <sentence>``, its body the grid of conditions and a heatmap) share
the header (:mod:`~experiments.reports.header`), the tables (:mod:`~experiments.reports.tables`)
and the judging sections (:mod:`~experiments.reports.judging`).
:func:`~experiments.reports.finish.finish_figure` judges, draws, writes and logs a finished
figure; :mod:`~experiments.reports.summary` rebuilds ``summary.md`` and updates ``reports/``;
:mod:`~experiments.reports.freshness` is ``python -m experiments check-reports``.
docs/figures.md says what a report holds and how it stays fresh.
"""

from experiments.reports.figure import render
from experiments.reports.finish import finish_figure
from experiments.reports.freshness import changed_dependencies, check_reports, report_problems
from experiments.reports.header import (
    DEPENDS,
    REPORTS,
    SUMMARY_END,
    SUMMARY_START,
    depends_digest,
    parse_header,
    provenance_lines,
    summary_block,
)
from experiments.reports.judging import (
    BEFORE,
    REDESIGNED,
    before_line,
    change_reason,
    judging_sections,
    shared_lines,
    verdict_line,
)
from experiments.reports.study import (
    budget_lines,
    conditions_table,
    held_out_lines,
    render_study,
    seed_floor_line,
)
from experiments.reports.summary import (
    regeneration,
    summary_of_results,
    update_reports,
    write_summary,
)
from experiments.reports.tables import (
    COLUMNS,
    MODEL,
    TIMES,
    convergence_table,
    deciding_table,
    power_table,
    runs_table,
    seed_range,
    sesoi_lines,
    tests_table,
)

__all__ = [
    "BEFORE",
    "COLUMNS",
    "DEPENDS",
    "MODEL",
    "REDESIGNED",
    "REPORTS",
    "SUMMARY_END",
    "SUMMARY_START",
    "TIMES",
    "before_line",
    "budget_lines",
    "change_reason",
    "changed_dependencies",
    "check_reports",
    "conditions_table",
    "convergence_table",
    "deciding_table",
    "depends_digest",
    "finish_figure",
    "held_out_lines",
    "judging_sections",
    "parse_header",
    "power_table",
    "provenance_lines",
    "regeneration",
    "render",
    "render_study",
    "report_problems",
    "runs_table",
    "seed_floor_line",
    "seed_range",
    "sesoi_lines",
    "shared_lines",
    "summary_block",
    "summary_of_results",
    "tests_table",
    "update_reports",
    "verdict_line",
    "write_summary",
]
