"""Reproduce the paper's figures over seeds, and study the claims that do not reproduce.

usage: python -m experiments <figure or study id ...> | all [seeds=K] [jobs=J] [--out DIR]
                             [--update-reports [--allow-dirty]] [hydra overrides ...]
       python -m experiments list            the figure and study ids and what each shows
       python -m experiments check-reports   are the committed reports/ from HEAD's code?

  seeds=K           run every run of a figure for seeds 0..K-1 (default: the figure's own count,
                    the one its committed report states); both sides of a comparison share seeds
  jobs=J            worker processes (default: the machine's cores; 1 runs in-process)
  --out DIR         where to write (default: outputs/experiments/<date>/<time>/, printed at the end)
  --update-reports  also copy the reports and figures into reports/ and update their entries in
                    reports/summary.md; refused with smoke=true, and with uncommitted changes
                    under pmoloc/ experiments/ conf/ data/ unless --allow-dirty (the reports
                    are then marked dirty)
  key=value         any Hydra override, applied to every run (e.g. smoke=true); not seed=

Each figure logs a parent MLflow run (experiment figure-<id>) with its runs nested under it, and
writes <id>.md (tables over seeds with 95 % CIs, the claim's tests and verdict), <id>/<id>.png
and .pdf, and summary.md. A study (study-<name>: a claim's test over a grid of conditions)
logs to experiment study-<name> and draws a heatmap of the conditions; its report ends in a
finding generated from the CIs. "all" runs every figure and study. Exit status: 0 if every
figure finished, 1 if a run failed, 2 for a usage error or a refused --update-reports.
"""

from __future__ import annotations

import datetime as dt
import sys
import time
from pathlib import Path

from experiments.studies import ENTRIES

USAGE = __doc__.split("\n\n", 1)[1]
CODE_DIRS_TEXT = "pmoloc/ experiments/ conf/ data/"


def _error(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def _int_arg(name: str, text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise ValueError(f"{name} must be a whole number >= 1, got {text!r}")
    return value


def check_reports_main() -> int:
    from experiments.reports import REPORTS, check_reports

    stale = check_reports()
    for fid, why in stale:
        print(f"stale: {fid}: {why}")
    if stale:
        print(f"{len(stale)} of {len(ENTRIES)} reports in {REPORTS} are stale; regenerate with "
              "`python -m experiments all --update-reports`")  # fmt: skip
        return 1
    print(f"all {len(ENTRIES)} reports in {REPORTS} were generated from HEAD's code")
    return 0


def main(argv: list[str]) -> int:
    if not argv or any(a in ("-h", "--help", "help") for a in argv):
        print(USAGE)
        return 0 if argv else 2
    if argv == ["list"]:
        width = max(map(len, ENTRIES))
        for fid, fig in ENTRIES.items():
            print(f"{fid:{width}}  {fig.title} ({len(fig.runs)} runs x {fig.seeds} seeds)")
        return 0
    if argv == ["check-reports"]:
        return check_reports_main()
    flags = {a for a in argv if a.startswith("--") and "=" not in a}
    unknown_flags = flags - {"--update-reports", "--allow-dirty", "--out"}
    if unknown_flags:
        return _error(f"unknown option {sorted(unknown_flags)[0]}; see --help")
    rest, out = [], None
    it = iter(argv)
    for a in it:
        if a == "--out":
            out = next(it, None)
            if out is None:
                return _error("--out needs a directory")
        elif a.startswith("--out="):
            out = a.split("=", 1)[1]
        elif a not in flags:
            rest.append(a)
    ids = [a for a in rest if "=" not in a]
    overrides = [a for a in rest if "=" in a and not a.startswith(("seeds=", "jobs="))]
    try:
        seeds = next((_int_arg("seeds", a[6:]) for a in rest if a.startswith("seeds=")), None)
        jobs = next((_int_arg("jobs", a[5:]) for a in rest if a.startswith("jobs=")), None)
    except ValueError as exc:
        return _error(str(exc))
    if any(o.split("=", 1)[0].lstrip("+~") == "seed" for o in overrides):
        return _error("seed= is set per run by the seeds machinery; use seeds=K (seeds 0..K-1)")
    if not ids:
        return _error("no figure id given; expected one of: all " + " ".join(ENTRIES))
    if ids == ["all"]:
        ids = list(ENTRIES)
    unknown = [i for i in ids if i not in ENTRIES]
    if unknown:
        return _error(f"unknown figure id {unknown[0]!r}; expected one of: all {' '.join(ENTRIES)}")
    update = "--update-reports" in flags
    if "--allow-dirty" in flags and not update:
        return _error("--allow-dirty goes with --update-reports")
    from experiments.runner import compose_run, run_figures  # heavy imports only when running

    if update:
        from pmoloc.provenance import CODE_DIRS, dirty_paths

        if compose_run(overrides).get("smoke"):
            return _error("--update-reports refused with smoke=true: smoke runs are not results")
        dirty = dirty_paths(CODE_DIRS)
        if dirty and "--allow-dirty" not in flags:
            return _error(f"--update-reports refused: uncommitted changes under {CODE_DIRS_TEXT}"
                          f"({', '.join(dirty[:5])}); commit them, or add --allow-dirty to mark "
                          "the reports dirty")  # fmt: skip
    out_dir = Path(out) if out else Path("outputs/experiments") / dt.datetime.now().strftime(
        "%Y-%m-%d/%H-%M-%S")  # fmt: skip
    tic = time.perf_counter()
    results = run_figures(ids, overrides, out_dir, seeds=seeds, jobs=jobs)
    wall = time.perf_counter() - tic
    from experiments.reports import REPORTS, summary_of_results, update_reports

    print(summary_of_results(results))
    print(f"wrote {out_dir.resolve()} ({wall / 60:.1f} min)")
    if update:
        update_reports(results, out_dir, all_wall_s=wall if set(ids) == set(ENTRIES) else None)
        print(f"updated {REPORTS} for {' '.join(r.figure.id for r in results if r.report)}")
    return 1 if any(r.claim is None for r in results) else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
