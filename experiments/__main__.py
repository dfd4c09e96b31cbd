"""``python -m experiments``: reproduce the paper's figures over seeds, and study the claims
that do not reproduce (docs/command-line.md, docs/figures.md).

Three commands: ``run`` (the default: ``python -m experiments fig9a`` is ``... run fig9a``),
``list`` and ``check-reports``; ``--help`` after any of them says more.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import sys
import textwrap
import time
from collections.abc import Sequence
from pathlib import Path

from experiments.studies import ENTRIES

PROG = "python -m experiments"
CODE_DIRS_TEXT = "pmoloc/ experiments/ conf/ data/"

RUN_DESCRIPTION = """\
Run figures and studies over seeds, each in its own output directory.

Each figure logs a parent MLflow run (experiment figure-<id>) with its runs nested under it, and
writes <id>.md (tables over seeds with 95 % CIs, the claim's tests and verdict), <id>/<id>.png
and .pdf, and summary.md. A study (study-<name>: a claim's test over a grid of conditions)
logs to experiment study-<name> and draws a heatmap of the conditions; its report ends in a
finding generated from the conditions' deciding tests (Holm over the conditions), then a
held-out confirmation: the conditions that survived are run again at seeds 1000-1009 (2 with
smoke=true) and the report says whether they replicate. "all" runs every figure and study; a
run shared by several figures is computed once."""

RUN_EPILOG = """\
other commands:
  python -m experiments list            the figure and study ids and what each shows
  python -m experiments check-reports   are the committed reports/ from HEAD's code?

exit status: 0 if every figure finished, 1 if a run failed, 2 for a usage error or a refused
--update-reports, 130 if interrupted.

examples:
  python -m experiments fig9a smoke=true seeds=2 jobs=2
  python -m experiments all --update-reports --stale-only

""" + textwrap.fill("ids: " + " ".join(ENTRIES), 96)

TARGETS_HELP = """\
figure or study ids (or "all"), and key=value settings: seeds=K runs every run of a figure
for seeds 0..K-1 (default: the figure's own count, the one its committed report states; 2
with smoke=true; both sides of a comparison share seeds; a study's held-out stage keeps its
own seeds from 1000); jobs=J worker processes (default:
the machine's cores; 1 runs in-process); any other key=value is a Hydra override applied to
every run (e.g. smoke=true), but not seed="""

CHECK_DESCRIPTION = """\
Are the committed reports/ generated from HEAD's code? A report is fresh when every run it
rests on has the same identity now (its <id>/depends.json); each stale one is named with what
changed. Exit status 0 if all are fresh, 1 if one is stale."""


class UsageError(ValueError):
    """A command line that names no valid request: one line, exit status 2."""


def run_parser() -> argparse.ArgumentParser:
    """The parser of ``python -m experiments [run] ID ... [key=value ...] [options]``."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        usage=f"{PROG} [run] ID [ID ...] | all [key=value ...] [options]",
        description=RUN_DESCRIPTION,
        epilog=RUN_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False,
    )
    add = parser.add_argument
    add("targets", nargs="*", metavar="ID|all|key=value", help=TARGETS_HELP)
    add(
        "--out",
        metavar="DIR",
        help="where to write (default: outputs/experiments/<date>/<time>/, printed at the end)",
    )
    add(
        "--no-cache",
        action="store_true",
        help="compute every run, even those in the run cache (.cache/runs/, or "
        "$PMOLOC_RUN_CACHE): a run is looked up by its identity (its resolved config, the "
        "normalised code of the modules it can execute, the data files it reads)",
    )
    add(
        "--update-reports",
        action="store_true",
        help="also copy the reports and figures into reports/ and update their entries in "
        "reports/summary.md; refused with smoke=true, with overrides or a seed count other "
        f"than each figure's, and with uncommitted changes under {CODE_DIRS_TEXT} unless "
        "--allow-dirty (the reports are then marked dirty)",
    )
    add(
        "--stale-only",
        action="store_true",
        help="with --update-reports: only the given figures that check-reports calls stale",
    )
    add(
        "--allow-dirty",
        action="store_true",
        help="with --update-reports: update from uncommitted code, marking the reports dirty",
    )
    return parser


def command_parsers() -> dict[str, argparse.ArgumentParser]:
    """The parsers of the commands other than ``run``, by name."""
    listing = argparse.ArgumentParser(
        prog=f"{PROG} list", description="The figure and study ids and what each shows."
    )
    check = argparse.ArgumentParser(
        prog=f"{PROG} check-reports",
        description=CHECK_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    return {"list": listing, "check-reports": check}


def _error(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def _count(name: str, text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise UsageError(f"{name} must be a whole number >= 1, got {text!r}")
    return value


def list_main() -> int:
    width = max(map(len, ENTRIES))
    for fid, fig in ENTRIES.items():
        print(f"{fid:{width}}  {fig.title} ({len(fig.runs)} runs x {fig.seeds} seeds)")
    return 0


def check_reports_main() -> int:
    from experiments.reports import REPORTS, check_reports

    stale = check_reports()
    for fid, why in stale:
        print(f"stale: {fid}: {why}")
    if stale:
        print(
            f"{len(stale)} of {len(ENTRIES)} reports in {REPORTS} are stale; regenerate with "
            "`python -m experiments all --update-reports`"
        )
        return 1
    print(f"all {len(ENTRIES)} reports in {REPORTS} were generated from HEAD's code")
    return 0


class Request:
    """A checked ``run`` command line: the figure ids, the overrides, the seeds and jobs."""

    def __init__(self, args: argparse.Namespace) -> None:
        rest = list(args.targets)
        ids = [a for a in rest if "=" not in a]
        overrides = [a for a in rest if "=" in a and not a.startswith(("seeds=", "jobs="))]
        self.seeds = next((_count("seeds", a[6:]) for a in rest if a.startswith("seeds=")), None)
        self.jobs = next((_count("jobs", a[5:]) for a in rest if a.startswith("jobs=")), None)
        if any(o.split("=", 1)[0].lstrip("+~") == "seed" for o in overrides):
            raise UsageError(
                "seed= is set per run by the seeds machinery; use seeds=K (seeds 0..K-1)"
            )
        choices = "all " + " ".join(ENTRIES)
        if not ids:
            raise UsageError(f"no figure id given; expected one of: {choices}")
        if ids == ["all"]:
            ids = list(ENTRIES)
        unknown = [i for i in ids if i not in ENTRIES]
        if unknown:
            raise UsageError(f"unknown figure id {unknown[0]!r}; expected one of: {choices}")
        self.update, self.stale_only, self.allow_dirty = (
            args.update_reports,
            args.stale_only,
            args.allow_dirty,
        )
        for flag, given in (("--allow-dirty", self.allow_dirty), ("--stale-only", self.stale_only)):
            if given and not self.update:
                raise UsageError(f"{flag} goes with --update-reports")
        if self.update:
            if any(_is_smoke(o) for o in overrides):
                raise UsageError(
                    "--update-reports refused with smoke=true: smoke runs are not results"
                )
            if overrides:
                raise UsageError(
                    f"--update-reports refused with overrides ({' '.join(overrides)}): "
                    "a report states its figure's own runs"
                )
            if self.seeds is not None and (
                other := [i for i in ids if ENTRIES[i].seeds != self.seeds]
            ):
                raise UsageError(
                    f"--update-reports refused with seeds={self.seeds}: {other[0]} states "
                    f"{ENTRIES[other[0]].seeds} seeds (omit seeds=)"
                )
        self.ids, self.overrides = ids, overrides
        self.out, self.cache = args.out, not args.no_cache


def _is_smoke(override: str) -> bool:
    key, value = override.split("=", 1)
    return key.lstrip("+~") == "smoke" and value.lower() == "true"


def run_main(request: Request) -> int:
    from experiments.runner import compose_run, run_figures  # heavy imports only when running
    from pmoloc import numerics
    from pmoloc.errors import ConfigError, one_line

    try:
        numerics.configure()  # the report statistics' BLAS threads, as in every run
    except ConfigError as exc:
        return _error(one_line(exc))
    ids = request.ids
    if request.update:
        from pmoloc.tracking.provenance import CODE_DIRS, dirty_paths

        if compose_run(request.overrides).get("smoke"):
            return _error("--update-reports refused with smoke=true: smoke runs are not results")
        dirty = dirty_paths(CODE_DIRS)
        if dirty and not request.allow_dirty:
            return _error(
                f"--update-reports refused: uncommitted changes under {CODE_DIRS_TEXT} "
                f"({', '.join(dirty[:5])}); commit them, or add --allow-dirty to mark "
                "the reports dirty"
            )
        if request.stale_only:
            from experiments.reports import check_reports

            stale = {fid for fid, _ in check_reports(ids=ids)}
            ids = [i for i in ids if i in stale]
            if not ids:
                print("every report asked for is fresh: nothing to regenerate")
                return 0
    if request.out:
        out_dir = Path(request.out)
    else:
        out_dir = Path("outputs/experiments") / dt.datetime.now().strftime("%Y-%m-%d/%H-%M-%S")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        if not os.access(out_dir, os.W_OK | os.X_OK):
            raise PermissionError(13, "not writable")
    except OSError as exc:
        return _error(f"--out {out_dir}: cannot be written ({exc.strerror or exc})")
    from pmoloc import signals
    from pmoloc.tracking.runcache import RunCache

    cache = RunCache().directory if request.cache else None
    signals.install()  # SIGTERM, SIGHUP, ...: as Ctrl-C (the workers end, the runs are KILLED)
    tic = time.perf_counter()
    try:
        results = run_figures(
            ids, request.overrides, out_dir, seeds=request.seeds, jobs=request.jobs, cache=cache
        )
    except KeyboardInterrupt as exc:
        why = f" ({exc})" if str(exc) else ""
        print(
            f"\ninterrupted{why}: the figures' runs ended, no report updated; partial "
            f"outputs in {out_dir}",
            file=sys.stderr,
        )
        return 130
    wall = time.perf_counter() - tic
    from experiments.reports import REPORTS, summary_of_results, update_reports

    print(summary_of_results(results))
    hits = sum(r.hits for r in results)
    total = sum(  # a study's held-out runs count too: they are looked up like the rest
        len(r.seeds) * len(r.figure.runs) + sum(map(len, r.held_rows.values())) for r in results
    )
    if cache:
        print(f"run cache: {hits} of {total} runs read from {cache}")
    else:
        print("run cache: not used (--no-cache)")
    print(f"wrote {out_dir.resolve()} ({wall / 60:.1f} min)")
    if request.update:
        all_wall_s = wall if set(ids) == set(ENTRIES) else None
        try:
            with signals.shielded("updating reports/"):
                update_reports(results, out_dir, all_wall_s=all_wall_s)
        except OSError as exc:
            return _error(f"cannot update {REPORTS}: {exc.strerror or exc}")
        print(f"updated {REPORTS} for {' '.join(r.figure.id for r in results if r.report)}")
    return 1 if any(r.claim is None for r in results) else 0


def main(argv: Sequence[str]) -> int:
    """The command line; returns the exit status (argparse's own errors and ``--help`` too)."""
    argv = list(argv)
    commands = command_parsers()
    try:
        if argv and argv[0] in commands:
            commands[argv[0]].parse_args(argv[1:])
            return list_main() if argv[0] == "list" else check_reports_main()
        if argv[:1] == ["help"]:
            argv = ["--help"]
        if argv[:1] == ["run"]:
            argv = argv[1:]
        parser = run_parser()
        if not argv:
            parser.print_usage(sys.stderr)
            return _error("no figure id given; see --help")
        request = Request(parser.parse_intermixed_args(argv))
    except SystemExit as exc:  # --help (0), or argparse's usage error (2, already printed)
        return exc.code if isinstance(exc.code, int) else 2
    except UsageError as exc:
        return _error(str(exc))
    return run_main(request)


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:]))
    except KeyboardInterrupt:  # before the runs started (imports, composing the configs)
        print("\ninterrupted: nothing was run", file=sys.stderr)
        sys.exit(130)
