"""Run a figure's set: compose each run through Hydra, log a parent MLflow run with the runs
nested under it, draw the figure (PNG and PDF), and write the table beside the paper's numbers
to ``reports/<id>.md`` and to MLflow."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hydra import compose, initialize_config_dir
from matplotlib.figure import Figure as MplFigure
from omegaconf import OmegaConf

from experiments.figures import FIGURES, Figure
from pmoloc.plots import comparison_figure
from pmoloc.runner import Outcome, run_experiment
from pmoloc.tracking import PROJECT_ROOT, RunTracker

CONF_DIR = PROJECT_ROOT / "conf"
REPORTS = PROJECT_ROOT / "reports"
COLUMNS = ("mean_tracking_error", "final_tracking_error", "converged_iteration", "rise_time_s",
           "settling_time_s", "overshoot_pct", "compute_time_s")  # fmt: skip
SHORT = {"mean_tracking_error": "mean err (°)", "final_tracking_error": "final err (°)",
         "converged_iteration": "iter to ε", "rise_time_s": "rise (s)",
         "settling_time_s": "settle (s)", "overshoot_pct": "overshoot (%)",
         "compute_time_s": "compute (s)"}  # fmt: skip


@dataclass
class FigureResult:
    figure: Figure
    rows: dict[str, dict]
    reproduced: bool
    sentence: str
    table: str
    wall_s: float


def compose_run(overrides: Sequence[str]) -> dict:
    """The resolved config of ``conf/config.yaml`` with ``overrides`` (as ``run.py`` sees it)."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=list(overrides))
    return OmegaConf.to_container(cfg, resolve=True)


def progress(done: int, total: int, text: str) -> None:
    width = 24
    filled = int(width * done / max(total, 1))
    bar = "#" * filled + "-" * (width - filled)
    print(f"\r[{bar}] {done}/{total} {text:<60}", end="", file=sys.stderr, flush=True)


def run_figure(
    fig: Figure, overrides: Sequence[str] = (), out_root: Path = REPORTS
) -> FigureResult:
    """Run every member of ``fig`` (with extra ``overrides``), log and draw it."""
    tic = time.perf_counter()
    out = out_root / fig.id
    out.mkdir(parents=True, exist_ok=True)
    base = compose_run([*fig.common, *overrides])
    parent = RunTracker(
        out, experiment=f"figure-{fig.id}", run_name=f"{fig.id}: {fig.title}",
        tracking_uri=base["mlflow"].get("tracking_uri"),
        tags={"figure": fig.id, "overrides": " ".join(overrides)},
    )  # fmt: skip
    outcomes: dict[str, Outcome] = {}
    try:
        for k, (label, run_overrides) in enumerate(fig.runs):
            progress(k, len(fig.runs), f"{fig.id}: {label}")
            cfg = compose_run([*fig.common, *run_overrides, *overrides])
            cfg["mlflow"]["experiment"] = f"figure-{fig.id}"
            outcomes[label] = run_experiment(
                cfg, out / "runs" / _slug(label), parent_run_id=parent.run_id,
                run_name=f"{fig.id} {label}", tags={"figure": fig.id, "label": label},
            )  # fmt: skip
            if outcomes[label].result.status != "FINISHED":
                raise RuntimeError(f"{fig.id} {label}: {outcomes[label].result.reason}")
        progress(len(fig.runs), len(fig.runs), f"{fig.id}: done")
        print(file=sys.stderr)
        rows = {label: o.summary for label, o in outcomes.items()}
        reproduced, sentence = fig.claim(rows) if fig.claim else (True, "")
        table = markdown_table(fig, rows)
        report = f"## {fig.id}: {fig.title}\n\n{table}\n\n**Claim** ({'reproduced' if reproduced else 'not reproduced'}): {sentence}\n"  # noqa: E501
        (out_root / f"{fig.id}.md").write_text(report)
        parent.client.log_text(parent.run_id, report, f"{fig.id}.md")
        mpl = draw(fig, outcomes)
        parent.log_figure(mpl, f"{fig.id}.png")
        mpl.savefig(out / f"{fig.id}.pdf")
        parent.log_file(out / f"{fig.id}.pdf")
        parent.log_metrics({f"{_slug(label)}.{key}": float(row[key]) for label, row in
                            rows.items() for key in COLUMNS})  # fmt: skip
        parent.client.set_tag(parent.run_id, "claim_reproduced", str(reproduced))
        parent.end("FINISHED")
    except BaseException as exc:
        parent.end("KILLED" if isinstance(exc, KeyboardInterrupt) else "FAILED", repr(exc))
        raise
    return FigureResult(fig, rows, reproduced, sentence, table, time.perf_counter() - tic)


def markdown_table(fig: Figure, rows: dict[str, dict]) -> str:
    """Reproduced numbers per run, with the paper's beside them where it gives any."""
    head = "| run | " + " | ".join(SHORT[c] for c in COLUMNS) + " |"
    lines = [head, "|---" * (len(COLUMNS) + 1) + "|"]
    for label, row in rows.items():
        paper = fig.paper.get(label, {})
        cells = []
        for c in COLUMNS:
            v = _fmt(row[c], c)
            cells.append(f"{v} (paper {_fmt(paper[c], c)})" if c in paper else v)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _fmt(v: float, key: str) -> str:
    if key == "converged_iteration":
        return str(int(v))
    return "nan" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}"


def _slug(label: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in label).strip("_")


def draw(fig: Figure, outcomes: dict[str, Outcome]) -> MplFigure:
    """The paper-style figure: runs overlaid (angle vs time, error per iteration) or panels."""
    runs = {}
    for label, o in outcomes.items():
        ts = o.result.timeseries.as_arrays()
        keep = ts["iteration"] >= 0
        runs[label] = {"t": ts["t"][keep], "angle": ts["angle"][keep],
                       "reference": ts["reference"][keep],
                       "errors": [it.tracking_error for it in o.result.iterations]}  # fmt: skip
    if fig.layout == "overlay":
        return comparison_figure(runs, title=f"{fig.id}: {fig.title}")
    mpl = MplFigure(figsize=(8.0, 2.6 * len(runs)), layout="constrained")
    axes = np.atleast_1d(mpl.subplots(len(runs), 1))
    for ax, (label, run) in zip(axes, runs.items(), strict=True):
        ax.plot(run["t"], run["reference"], "k--", linewidth=1.1, label="reference")
        ax.plot(
            run["t"],
            run["angle"],
            linewidth=1.3,
            label=f"{label} (mean {np.mean(run['errors']):.2f}°)",
        )
        ax.set_ylabel("angle (°)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    mpl.suptitle(f"{fig.id}: {fig.title}")
    return mpl


def run_all(ids: Sequence[str], overrides: Sequence[str] = ()) -> list[FigureResult]:
    """Run several figures and write ``reports/summary.md``."""
    tic = time.perf_counter()
    results = []
    for k, fid in enumerate(ids):
        print(f"== [{k + 1}/{len(ids)}] {fid}: {FIGURES[fid].title}", file=sys.stderr)
        results.append(run_figure(FIGURES[fid], overrides))
    wall = time.perf_counter() - tic
    lines = ["# Reproduced figures", "",
             f"`python -m experiments {' '.join(ids) if len(ids) < len(FIGURES) else 'all'}"
             f"{' ' + ' '.join(overrides) if overrides else ''}`: {wall / 60:.1f} min wall time "
             "on this machine. Fig. 3: the GP surrogate of A (D1/D2, the paper's Section IV "
             "protocol); the other figures: the physical simulator. Numbers from summary.json.",
             ""]  # fmt: skip
    for r in results:
        lines += [f"## {r.figure.id}: {r.figure.title} ({r.wall_s:.0f} s)", "", r.table, "",
                  f"**Claim {'reproduced' if r.reproduced else 'NOT reproduced'}:** {r.sentence}",
                  ""]  # fmt: skip
    REPORTS.mkdir(exist_ok=True)
    (REPORTS / "summary.md").write_text("\n".join(lines))
    print(f"wrote {REPORTS / 'summary.md'} ({wall / 60:.1f} min)", file=sys.stderr)
    return results
