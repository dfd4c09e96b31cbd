"""Finish one figure or study whose runs have all ended: judge its claim (and a study's
held-out confirmation), draw it, write its report, ``runs.csv`` and dependency record, and log
them to its MLflow parent run."""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from experiments.figures.rows import values
from experiments.figures.types import Figure
from experiments.reports.figure import render
from experiments.reports.header import DEPENDS, depends_digest, provenance_lines
from experiments.reports.tables import COLUMNS, TIMES
from experiments.results import FigureResult
from pmoloc.analysis.aggregate import describe_metric, metric_name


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
    n_runs = len(records) + (len(confirmation[1]) if confirmation else 0)  # held-out ones too
    report = render(fig, result, provenance_lines(seeds, wall_s, n_runs, smoke, digest, hits))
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
