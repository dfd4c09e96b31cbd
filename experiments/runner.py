"""Run figures over seeds: compose each run through Hydra, run the runs of every figure in a
process pool (one worker per core), nest them under one MLflow parent run per figure, then
judge the figure's claim, draw it and write its report (:mod:`experiments.reports`). A study
(:mod:`experiments.studies`) runs as a figure whose runs are its conditions × arms.

A run is one ``(figure, label, seed)``; the worker composes its config, runs it with
:func:`pmoloc.runner.run_experiment` (its MLflow child run, ``summary.json``,
``timeseries.csv``) and returns a :class:`Record`: the summary, plus the trajectory of the
figure's first seed for drawing. Results do not depend on the number of workers: each run is
seeded by its config alone.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from experiments.figures import Claim, Figure, slug
from experiments.studies import ENTRIES
from pmoloc.provenance import PROJECT_ROOT, command_line, export_command
from pmoloc.system import usable_cores

CONF_DIR = PROJECT_ROOT / "conf"


@dataclass(frozen=True)
class Task:
    """One run of a figure: a label at a seed."""

    fig_id: str
    label: str
    overrides: tuple[str, ...]
    seed: int
    out_dir: str
    parent_run_id: str
    keep_series: bool  #: return the trajectory (the figure's first seed: drawn)


@dataclass
class Record:
    """What a run returned: its summary (``summary.json`` + ``step_duration_s``) and status."""

    task: Task
    summary: dict[str, Any]
    status: str
    reason: str
    wall_s: float  #: the run's wall time, set-up and logging included
    series: dict[str, np.ndarray] | None = None


@dataclass
class FigureResult:
    """A finished figure: its rows over seeds, the claim, and where its report went."""

    figure: Figure
    seeds: tuple[int, ...]
    rows: dict[str, list[dict]]
    series: dict[str, dict[str, np.ndarray]]
    claim: Claim | None
    wall_s: float  #: the sum of its runs' wall times
    smoke: bool
    report: Path | None = None
    failed: list[str] = field(default_factory=list)


def compose_run(overrides: Sequence[str]) -> dict:
    """The resolved config of ``conf/config.yaml`` with ``overrides`` (as ``run.py`` sees it)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="config", overrides=list(overrides))
    return OmegaConf.to_container(cfg, resolve=True)


def experiment_name(fid: str) -> str:
    """The MLflow experiment of a figure (``figure-<id>``) or a study (its id, ``study-...``)."""
    return fid if fid.startswith("study-") else f"figure-{fid}"


def run_task(task: Task) -> Record:
    """Run one task (in a worker process or in-process) and return its record."""
    tic = time.perf_counter()

    from pmoloc.runner import run_experiment

    cfg = compose_run(task.overrides)
    cfg["mlflow"]["experiment"] = experiment_name(task.fig_id)
    smoke = " (smoke)" if cfg.get("smoke") else ""
    outcome = run_experiment(
        cfg, task.out_dir, parent_run_id=task.parent_run_id,
        run_name=f"{task.fig_id} {task.label} seed{task.seed}{smoke}",
        tags={"figure": task.fig_id, "label": task.label, "seed": str(task.seed)},
    )  # fmt: skip
    duration = float(outcome.config["reference"].get("step_duration_s", 3.0))  # after smoke
    summary = {**outcome.summary, "seed": task.seed, "step_duration_s": duration}
    series = None
    if task.keep_series:
        ts = outcome.result.timeseries.as_arrays()
        keep = ts["iteration"] >= 0
        series = {k: v[keep] for k, v in ts.items()}
    status, reason = outcome.result.status, outcome.result.reason
    return Record(task, summary, status, reason, time.perf_counter() - tic, series)


def _init_worker(command: str) -> None:
    export_command(command)  # the worker's runs carry the command that started the figure
    os.environ["OMP_NUM_THREADS"] = "1"  # one core per worker (OpenMP pools started later)


def _execute(tasks: Sequence[Task], jobs: int) -> Iterator[tuple[Task, Record | BaseException]]:
    """Run ``tasks`` on ``jobs`` processes (in-process if 1), yielding as they finish."""
    if jobs <= 1:
        for task in tasks:
            try:
                yield task, run_task(task)
            except Exception as exc:  # a bad override, an environment error: one run's failure
                yield task, exc
        return
    ctx = multiprocessing.get_context("spawn")  # no fork of a process holding torch threads
    with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker,
                             initargs=(command_line(),)) as pool:  # fmt: skip
        pending: dict[Future, Task] = {pool.submit(run_task, t): t for t in tasks}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    task = pending.pop(fut)
                    exc = fut.exception()
                    yield task, exc if exc is not None else fut.result()
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise


def progress(done: int, total: int, text: str) -> None:
    width = 24
    filled = int(width * done / max(total, 1))
    bar = "#" * filled + "-" * (width - filled)
    print(f"\r[{bar}] {done}/{total} {text:<60}", end="", file=sys.stderr, flush=True)


def default_jobs() -> int:
    """One worker per usable core."""
    return usable_cores()


def run_figures(
    ids: Sequence[str],
    overrides: Sequence[str] = (),
    out_root: str | Path = "outputs/experiments",
    seeds: int | None = None,
    jobs: int | None = None,
) -> list[FigureResult]:
    """Run figures ``ids`` over seeds and write their reports to ``out_root``.

    Args:
        ids: figure and study ids of :data:`experiments.studies.ENTRIES`.
        overrides: Hydra overrides applied to every run (not ``seed``: use ``seeds``).
        out_root: the output directory (reports, figures, every run's files).
        seeds: seeds ``0..seeds-1`` for every figure; default: each figure's own count.
        jobs: worker processes; default: the machine's cores (1 runs in-process).

    Returns:
        One :class:`FigureResult` per figure; a figure with a failed run has no claim.
    """
    from experiments.reports import finish_figure, write_summary
    from pmoloc.tracking import RunTracker

    out_root = Path(out_root)
    out_root.mkdir(parents=True, exist_ok=True)
    jobs = default_jobs() if jobs is None else jobs
    tic = time.perf_counter()
    base = compose_run(list(overrides))
    smoke = bool(base.get("smoke"))
    uri = base["mlflow"].get("tracking_uri")
    parents: dict[str, Any] = {}
    tasks: list[Task] = []
    counts: dict[str, int] = {}
    for fid in ids:
        fig = ENTRIES[fid]
        k = seeds or fig.seeds
        parents[fid] = RunTracker(
            out_root / fid, experiment=experiment_name(fid),
            run_name=f"{fid}: {fig.title}, seeds 0-{k - 1}{' (smoke)' if smoke else ''}",
            tracking_uri=uri, tags={"figure": fid, "overrides": " ".join(overrides),
                                    "seeds": str(k), "smoke": str(smoke).lower()},
        )  # fmt: skip
        for label, run_overrides in fig.runs:
            for seed in range(k):
                tasks.append(Task(
                    fid, label, (*fig.common, *run_overrides, *overrides, f"seed={seed}"), seed,
                    str(out_root / fid / "runs" / slug(label) / f"seed{seed}"),
                    parents[fid].run_id, keep_series=seed == 0 and fig.study is None,
                ))  # fmt: skip
        counts[fid] = len(fig.runs) * k
    tasks.sort(key=lambda t: "pilco" not in " ".join(t.overrides))  # longest first
    records: dict[str, list[Record]] = {fid: [] for fid in ids}
    errors: dict[str, list[str]] = {fid: [] for fid in ids}
    results: dict[str, FigureResult] = {}
    ended = dict.fromkeys(ids, 0)
    try:
        for done, (task, rec) in enumerate(_execute(tasks, jobs), start=1):
            progress(done, len(tasks), f"{task.fig_id}: {task.label}, seed {task.seed}")
            fid = task.fig_id
            if isinstance(rec, BaseException):
                errors[fid].append(f"{task.label} seed {task.seed}: {rec!r}")
            else:
                records[fid].append(rec)
                if rec.status != "FINISHED":
                    errors[fid].append(f"{task.label} seed {task.seed}: {rec.reason}")
            ended[fid] += 1
            if ended[fid] == counts[fid]:
                results[fid] = finish_figure(
                    ENTRIES[fid], records[fid], errors[fid], parents[fid], out_root,
                    wall_s=sum(r.wall_s for r in records[fid]), smoke=smoke,
                )  # fmt: skip
    except BaseException as exc:
        for fid, parent in parents.items():
            if fid not in results:
                parent.end("KILLED" if isinstance(exc, KeyboardInterrupt) else "FAILED", repr(exc))
        raise
    finally:
        print(file=sys.stderr)
    ordered = [results[fid] for fid in ids]
    everything = set(ids) == set(ENTRIES)
    write_summary(out_root, time.perf_counter() - tic if everything else None)
    return ordered
