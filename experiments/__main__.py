"""Reproduce the paper's figures over seeds, and study the claims that do not reproduce.

usage: python -m experiments <figure or study id ...> | all [seeds=K] [jobs=J] [--out DIR]
                             [--no-cache] [--update-reports [--stale-only] [--allow-dirty]]
                             [hydra overrides ...]
       python -m experiments list            the figure and study ids and what each shows
       python -m experiments check-reports   are the committed reports/ from HEAD's code?

  seeds=K           run every run of a figure for seeds 0..K-1 (default: the figure's own count,
                    the one its committed report states; 2 with smoke=true); both sides of a
                    comparison share seeds
  jobs=J            worker processes (default: the machine's cores; 1 runs in-process)
  --out DIR         where to write (default: outputs/experiments/<date>/<time>/, printed at the end)
  --no-cache        compute every run, even those in the run cache (.cache/runs/, or
                    $PMOLOC_RUN_CACHE): a run is looked up by its identity (its resolved config,
                    the normalised code of the modules it can execute, the data files it reads)
  --update-reports  also copy the reports and figures into reports/ and update their entries in
                    reports/summary.md; refused with smoke=true, with overrides or a seed
                    count other than each figure's, and with uncommitted changes under
                    pmoloc/ experiments/ conf/ data/ unless --allow-dirty (the reports are
                    then marked dirty)
  --stale-only      with --update-reports: only the given figures that check-reports calls
                    stale
  key=value         any Hydra override, applied to every run (e.g. smoke=true); not seed=

Each figure logs a parent MLflow run (experiment figure-<id>) with its runs nested under it, and
writes <id>.md (tables over seeds with 95 % CIs, the claim's tests and verdict), <id>/<id>.png
and .pdf, and summary.md. A study (study-<name>: a claim's test over a grid of conditions)
logs to experiment study-<name> and draws a heatmap of the conditions; its report ends in a
finding generated from the conditions' deciding tests (Holm over the conditions). "all" runs
every figure and study; a run shared by several figures is computed once. check-reports calls
a report fresh when every run it rests on has the same identity now (its <id>/depends.json),
and names what changed. Exit status: 0 if every figure finished, 1 if a run failed, 2 for a
usage error or a refused --update-reports, 130 if interrupted.
"""

from __future__ import annotations

import datetime as dt
import os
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
    unknown_flags = flags - {"--update-reports", "--allow-dirty", "--out", "--no-cache",
                             "--stale-only"}  # fmt: skip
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
    for flag in ("--allow-dirty", "--stale-only"):
        if flag in flags and not update:
            return _error(f"{flag} goes with --update-reports")
    if update:
        if any(o.split("=", 1)[0].lstrip("+~") == "smoke" and o.split("=", 1)[1].lower() ==
               "true" for o in overrides):  # fmt: skip
            return _error("--update-reports refused with smoke=true: smoke runs are not results")
        if overrides:
            return _error(f"--update-reports refused with overrides ({' '.join(overrides)}): "
                          "a report states its figure's own runs")  # fmt: skip
        if seeds is not None and (other := [i for i in ids if ENTRIES[i].seeds != seeds]):
            return _error(f"--update-reports refused with seeds={seeds}: {other[0]} states "
                          f"{ENTRIES[other[0]].seeds} seeds (omit seeds=)")  # fmt: skip
    from experiments.runner import compose_run, run_figures  # heavy imports only when running

    if update:
        from pmoloc.tracking.provenance import CODE_DIRS, dirty_paths

        if compose_run(overrides).get("smoke"):
            return _error("--update-reports refused with smoke=true: smoke runs are not results")
        dirty = dirty_paths(CODE_DIRS)
        if dirty and "--allow-dirty" not in flags:
            return _error(f"--update-reports refused: uncommitted changes under {CODE_DIRS_TEXT}"
                          f"({', '.join(dirty[:5])}); commit them, or add --allow-dirty to mark "
                          "the reports dirty")  # fmt: skip
        if "--stale-only" in flags:
            from experiments.reports import check_reports

            stale = {fid for fid, _ in check_reports(ids=ids)}
            ids = [i for i in ids if i in stale]
            if not ids:
                print("every report asked for is fresh: nothing to regenerate")
                return 0
    out_dir = Path(out) if out else Path("outputs/experiments") / dt.datetime.now().strftime(
        "%Y-%m-%d/%H-%M-%S")  # fmt: skip
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        if not os.access(out_dir, os.W_OK | os.X_OK):
            raise PermissionError(13, "not writable")
    except OSError as exc:
        return _error(f"--out {out_dir}: cannot be written ({exc.strerror or exc})")
    from pmoloc import signals
    from pmoloc.tracking.runcache import RunCache

    cache = None if "--no-cache" in flags else RunCache().directory
    signals.install()  # SIGTERM, SIGHUP, ...: as Ctrl-C (the workers end, the runs are KILLED)
    tic = time.perf_counter()
    try:
        results = run_figures(ids, overrides, out_dir, seeds=seeds, jobs=jobs, cache=cache)
    except KeyboardInterrupt as exc:
        why = f" ({exc})" if str(exc) else ""
        print(f"\ninterrupted{why}: the figures' runs ended, no report updated; partial "
              f"outputs in {out_dir}", file=sys.stderr)  # fmt: skip
        return 130
    wall = time.perf_counter() - tic
    from experiments.reports import REPORTS, summary_of_results, update_reports

    print(summary_of_results(results))
    hits = sum(r.hits for r in results)
    total = sum(len(r.seeds) * len(r.figure.runs) for r in results)
    print(f"run cache: {hits} of {total} runs read from {cache}" if cache else
          "run cache: not used (--no-cache)")  # fmt: skip
    print(f"wrote {out_dir.resolve()} ({wall / 60:.1f} min)")
    if update:
        try:
            with signals.shielded("updating reports/"):
                update_reports(results, out_dir,
                               all_wall_s=wall if set(ids) == set(ENTRIES) else None)  # fmt: skip
        except OSError as exc:
            return _error(f"cannot update {REPORTS}: {exc.strerror or exc}")
        print(f"updated {REPORTS} for {' '.join(r.figure.id for r in results if r.report)}")
    return 1 if any(r.claim is None for r in results) else 0


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:]))
    except KeyboardInterrupt:  # before the runs started (imports, composing the configs)
        print("\ninterrupted: nothing was run", file=sys.stderr)
        sys.exit(130)
