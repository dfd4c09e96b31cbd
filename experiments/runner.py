"""Run figures over seeds: compose each run through Hydra, run the runs of every figure in a
process pool (:mod:`experiments.pool`, one worker per core), nest them under one MLflow parent
run per figure, then judge the figure's claim, draw it and write its report
(:mod:`experiments.reports`). A study (:mod:`experiments.studies`) runs as a figure whose runs
are its conditions × arms.

A run is one ``(figure, label, seed)``; the worker composes its config, runs it with
:func:`pmoloc.runner.run_experiment` (its MLflow child run, ``summary.json``,
``timeseries.csv``) and returns a :class:`Record`: the summary, plus the trajectory of the
figure's first seed for drawing. Results do not depend on the number of workers: each run is
seeded by its config alone.

A figure's runs are at seeds ``seed_start..seed_start+K-1``
(:class:`~experiments.figures.Figure`); the seed is part of a run's resolved config and so of
its identity, which keeps the run cache's entries of different seeds apart. A study runs in
two stages (:class:`experiments.studies.Confirmation`): when its exploratory runs have ended,
the conditions that survived Holm are run again at the held-out seeds (1000 on), after every
figure's first-stage runs, and the study's report is written with both.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from experiments.figures import slug
from experiments.pool import execute, progress
from experiments.results import FigureResult, Record, Task, add_identity, new_depends
from experiments.studies import ENTRIES
from pmoloc.system import usable_cores
from pmoloc.tracking.provenance import PROJECT_ROOT

CONF_DIR = PROJECT_ROOT / "conf"


def _compose(overrides: Sequence[str], hydra_config: bool = False):
    from hydra import compose

    return compose(
        config_name="config", overrides=list(overrides), return_hydra_config=hydra_config
    )


def compose_run(overrides: Sequence[str]) -> dict:
    """The resolved config of ``conf/config.yaml`` with ``overrides`` (as ``run.py`` sees it)."""
    from hydra import initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = _compose(overrides)
    return OmegaConf.to_container(cfg, resolve=True)


def compose_seeds(overrides: Sequence[str], seeds: Sequence[int]) -> tuple[list[dict], dict]:
    """The resolved configs of ``overrides`` at each of ``seeds`` (one composition: ``seed`` is
    set before resolving, as ``seed=k`` would), and the config groups chosen
    (``{"controller": "pilco", ...}``). Call inside ``initialize_config_dir``."""
    from omegaconf import OmegaConf, open_dict

    cfg = _compose(overrides, hydra_config=True)
    choices = {
        k: v
        for k, v in OmegaConf.to_container(cfg.hydra.runtime.choices).items()
        if not k.startswith("hydra") and v is not None
    }
    with open_dict(cfg):
        del cfg["hydra"]
    out = []
    for seed in seeds:
        cfg.seed = seed
        out.append(OmegaConf.to_container(cfg, resolve=True))
    return out, choices


def experiment_name(fid: str) -> str:
    """The MLflow experiment of a figure (``figure-<id>``) or a study (its id, ``study-...``)."""
    return fid if fid.startswith("study-") else f"figure-{fid}"


def run_task(task: Task) -> Record:
    """Run one task (in a worker process or in-process) and return its record; with
    ``task.cache_dir``, a finished run is stored there under its identity."""
    tic = time.perf_counter()

    from pmoloc.runner import run_experiment

    cfg = task.config if task.config is not None else compose_run(task.overrides)
    cfg = {**cfg, "mlflow": {**cfg["mlflow"], "experiment": experiment_name(task.fig_id)}}
    smoke = " (smoke)" if cfg.get("smoke") else ""
    ident = task.identity or {}
    outcome = run_experiment(
        cfg,
        task.out_dir,
        parent_run_id=task.parent_run_id,
        run_name=f"{task.fig_id} {task.label} seed{task.seed}{smoke}",
        tags={
            "figure": task.fig_id,
            "label": task.label,
            "seed": str(task.seed),
            **({"run_identity": ident["key"]} if ident else {}),
        },
        figures=task.keep_series,
        extra={"identity": ident} if ident else None,
    )
    duration = float(outcome.config["reference"].get("step_duration_s", 3.0))  # after smoke
    summary = {**outcome.summary, "seed": task.seed, "step_duration_s": duration}
    ts = outcome.result.timeseries.as_arrays()
    keep = ts["iteration"] >= 0
    series = {k: v[keep] for k, v in ts.items()}
    status, reason = outcome.result.status, outcome.result.reason
    wall = time.perf_counter() - tic
    if task.cache_dir and ident and status == "FINISHED" and not outcome.interrupted:
        from pmoloc.tracking.runcache import RunCache

        RunCache(task.cache_dir).put(
            ident["key"],
            {
                "summary": summary,
                "status": status,
                "reason": reason,
                "wall_s": wall,
                "identity": ident,
                "label": task.label,
                "figure": task.fig_id,
            },
            series,
        )
    return Record(task, summary, status, reason, wall, series if task.keep_series else None)


def run_figures(
    ids: Sequence[str],
    overrides: Sequence[str] = (),
    out_root: str | Path = "outputs/experiments",
    seeds: int | None = None,
    jobs: int | None = None,
    cache: str | Path | None = None,
) -> list[FigureResult]:
    """Run figures ``ids`` over seeds and write their reports to ``out_root``.

    Every run's identity (:func:`pmoloc.tracking.runcache.identity`) is computed first; runs of the
    same identity (shared by several figures) are computed once, and with ``cache`` a run
    found there is not computed at all.

    Args:
        ids: figure and study ids of :data:`experiments.studies.ENTRIES`.
        overrides: Hydra overrides applied to every run (not ``seed``: use ``seeds``).
        out_root: the output directory (reports, figures, every run's files).
        seeds: seeds ``0..seeds-1`` for every figure; default: each figure's own count (2
            with ``smoke=true``, at most the figure's).
        jobs: worker processes; default: the machine's cores (1 runs in-process).
        cache: the run cache directory (:class:`pmoloc.tracking.runcache.RunCache`); ``None``: none.

    Returns:
        One :class:`FigureResult` per figure; a figure with a failed run has no claim.
    """
    from hydra import initialize_config_dir

    from experiments.reports import finish_figure, regeneration, write_summary
    from pmoloc.tracking import runcache
    from pmoloc.tracking.tracker import RunTracker

    out_root = Path(out_root)
    out_root.mkdir(parents=True, exist_ok=True)
    jobs = usable_cores() if jobs is None else jobs
    tic = time.perf_counter()
    store = runcache.RunCache(cache) if cache is not None else None
    runcache.forget()  # the modules as they are now
    tasks: list[Task] = []
    depends: dict[str, dict] = {}
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        base = _resolved(_compose(list(overrides)))
        smoke = bool(base.get("smoke"))
        uri = base["mlflow"].get("tracking_uri")
        for fid in ids:
            fig = ENTRIES[fid]
            k = seeds or (min(fig.seeds, SMOKE_SEEDS) if smoke else fig.seeds)
            where = [o for o in overrides if not o.lstrip("+~").startswith("mlflow.")]
            dep = depends[fid] = new_depends(fig, k, where, smoke)
            tasks += figure_tasks(fig, k, overrides, out_root, dep, store)
    parents: dict[str, Any] = {}
    for fid in ids:
        fig, k = ENTRIES[fid], depends[fid]["seeds"]
        parents[fid] = RunTracker(
            out_root / fid,
            experiment=experiment_name(fid),
            run_name=f"{fid}: {fig.title}, seeds 0-{k - 1}{' (smoke)' if smoke else ''}",
            tracking_uri=uri,
            tags={
                "figure": fid,
                "overrides": " ".join(overrides),
                "seeds": str(k),
                "smoke": str(smoke).lower(),
            },
        )
    tasks = [dataclasses.replace(t, parent_run_id=parents[t.fig_id].run_id) for t in tasks]
    counts = {fid: sum(t.fig_id == fid for t in tasks) for fid in ids}
    sharing = shared_runs(tasks)
    # one computation per identity: the first task of each runs, the others share its record
    groups: dict[str, list[Task]] = {}
    for t in tasks:
        groups.setdefault(t.identity["key"], []).append(t)
    hits: dict[str, Record] = {}
    if store is not None:
        for key, group in groups.items():
            if (found := store.get(key)) is not None:
                hits[key] = Record(
                    group[0],
                    found["summary"],
                    found["status"],
                    found["reason"],
                    float(found["wall_s"]),
                    found["series"],
                    cached=True,
                )
    todo = [g[0] for key, g in groups.items() if key not in hits]
    if any(g[0].keep_series is False and any(t.keep_series for t in g) for g in groups.values()):
        todo = [
            dataclasses.replace(
                t, keep_series=any(u.keep_series for u in groups[t.identity["key"]])
            )
            for t in todo
        ]
    todo.sort(key=lambda t: "pilco" not in " ".join(t.overrides))  # longest first
    shared = len(tasks) - len(groups)
    print(
        f"{len(tasks)} runs: {len(hits)} in the run cache, {len(todo)} to compute"
        + (f", {shared} shared by several figures (computed once)" if shared else ""),
        file=sys.stderr,
    )
    records: dict[str, list[Record]] = {fid: [] for fid in ids}
    errors: dict[str, list[str]] = {fid: [] for fid in ids}
    hit_counts = dict.fromkeys(ids, 0)
    results: dict[str, FigureResult] = {}
    ended = dict.fromkeys(ids, 0)

    def settle(key: str, rec: Record | BaseException, cached: bool) -> None:
        for t in groups[key]:
            fid = t.fig_id
            if isinstance(rec, BaseException):
                errors[fid].append(f"{t.label} seed {t.seed}: {rec!r}")
            else:
                mine = dataclasses.replace(
                    rec,
                    task=t,
                    series=rec.series if t.keep_series else None,
                    cached=cached,
                    shared=not cached and not _same_run(t, rec.task),
                )
                records[fid].append(mine)
                hit_counts[fid] += mine.cached
                if rec.status != "FINISHED":
                    errors[fid].append(f"{t.label} seed {t.seed}: {rec.reason}")
                elif mine.cached or mine.shared:
                    _write_cached_summary(t, rec.summary)
            ended[fid] += 1
            if ended[fid] == counts[fid] and ENTRIES[fid].study is not None:
                explored[fid] = records[fid]  # judged, and its survivors confirmed, below
            elif ended[fid] == counts[fid]:
                finish(fid)

    def finish(fid: str, confirmation: tuple | None = None) -> None:
        """Judge and write figure ``fid`` (a study: with its held-out stage's records)."""
        extra = [] if confirmation is None else confirmation[1]
        results[fid] = finish_figure(
            ENTRIES[fid],
            records[fid],
            errors[fid],
            parents[fid],
            out_root,
            wall_s=sum(r.wall_s for r in records[fid] + extra),
            smoke=smoke,
            depends=depends[fid],
            hits=hit_counts[fid] + sum(r.cached for r in extra),
            shared=sharing.get(fid, {}),
            scope=tuple(ids),
            confirmation=confirmation,
        )

    explored: dict[str, list[Record]] = {}
    try:
        for key, rec in hits.items():
            settle(key, rec, cached=True)
        for done, (task, rec) in enumerate(execute(todo, jobs, run_task), start=1):
            progress(done, len(todo), f"{task.fig_id}: {task.label}, seed {task.seed}")
            settle(task.identity["key"], rec, cached=False)
        if todo:
            print(file=sys.stderr)
        todo = []
        held = _confirm(
            explored, errors, depends, overrides, out_root, store, jobs, smoke, parents, CONF_DIR
        )
        for fid in explored:
            finish(fid, held[fid])
    except BaseException as exc:
        for fid, parent in parents.items():
            if fid not in results:
                parent.end("KILLED" if isinstance(exc, KeyboardInterrupt) else "FAILED", repr(exc))
        raise
    finally:
        if todo:
            print(file=sys.stderr)
    ordered = [results[fid] for fid in ids]
    if set(ids) == set(ENTRIES):
        write_summary(out_root, time.perf_counter() - tic, **regeneration(ordered))
    else:
        write_summary(out_root)
    return ordered


def figure_tasks(
    fig, k: int, overrides: Sequence[str], out_root: Path, dep: dict, store, where: str = "runs"
) -> list[Task]:
    """The tasks of ``fig`` at seeds ``fig.seed_start..fig.seed_start+k-1``, each with its
    resolved config and identity (added to ``dep``); their files go under
    ``out_root/<id>/<where>/``. Call inside ``initialize_config_dir``."""
    from pmoloc.tracking import runcache

    seeds = range(fig.seed_start, fig.seed_start + k)
    tasks = []
    for label, run_overrides in fig.runs:
        ov = (*fig.common, *run_overrides, *overrides)
        cfgs, choices = compose_seeds(ov, seeds)
        add_conf_files(dep, choices)
        for seed, cfg in zip(seeds, cfgs, strict=True):
            ident = runcache.identity(cfg)
            add_identity(dep, label, ident)
            tasks.append(
                Task(
                    fig.id,
                    label,
                    (*ov, f"seed={seed}"),
                    seed,
                    str(out_root / fig.id / where / slug(label) / f"seed{seed}"),
                    "",
                    keep_series=seed == fig.seed_start and fig.study is None,
                    config=cfg,
                    identity=ident.as_dict(),
                    cache_dir=None if store is None else str(store.directory),
                )
            )
    return tasks


def _confirm(
    explored, errors, depends, overrides, out_root, store, jobs, smoke, parents, conf_dir
) -> dict[str, tuple[Any, list[Record]]]:
    """The held-out stage of every study in ``explored`` (its exploratory records): judge
    the exploration, run the surviving conditions at the held-out seeds (cached runs read,
    the rest computed together), and return per study ``(held-out figure or None,
    records)``. A study with a failed run, or no surviving condition, runs nothing."""
    from hydra import initialize_config_dir

    plan: dict[str, Any] = {}
    tasks: list[Task] = []
    for fid, recs in explored.items():
        study = ENTRIES[fid].study
        if errors[fid]:
            plan[fid] = None
            continue
        order = {label: i for i, (label, _) in enumerate(ENTRIES[fid].runs)}
        recs = sorted(recs, key=lambda r: (order[r.task.label], r.task.seed))
        rows = {lab: [r.summary for r in recs if r.task.label == lab] for lab in order}
        survivors = [cond for cond, _ in study.survivors(ENTRIES[fid].claim(rows))]
        plan[fid] = study.confirmation_figure(survivors) if survivors else None
    with initialize_config_dir(config_dir=str(conf_dir), version_base="1.3"):
        for fid, fig in plan.items():
            if fig is None:
                continue
            k = min(fig.seeds, SMOKE_SEEDS) if smoke else fig.seeds
            dep = depends[fid]
            held = {"modules": {}, "conf": dep["conf"], "data": {}, "runs": {}}
            mine = figure_tasks(fig, k, overrides, out_root, held, store, where="held-out")
            dep["modules"].update(held["modules"])
            dep["data"].update(held["data"])
            dep["held_out"] = {"seed_start": fig.seed_start, "seeds": k, "runs": held["runs"]}
            tasks += [dataclasses.replace(t, parent_run_id=parents[fid].run_id) for t in mine]
    out: dict[str, tuple[Any, list[Record]]] = {fid: (fig, []) for fid, fig in plan.items()}
    groups: dict[str, list[Task]] = {}
    for t in tasks:
        groups.setdefault(t.identity["key"], []).append(t)

    def add(key: str, rec: Record | BaseException, cached: bool) -> None:
        for t in groups[key]:
            if isinstance(rec, BaseException):
                errors[t.fig_id].append(f"{t.label} seed {t.seed} (held-out): {rec!r}")
                continue
            out[t.fig_id][1].append(dataclasses.replace(rec, task=t, series=None, cached=cached))
            if rec.status != "FINISHED":
                errors[t.fig_id].append(f"{t.label} seed {t.seed} (held-out): {rec.reason}")
            elif cached:
                _write_cached_summary(t, rec.summary)

    todo = []
    for key, group in groups.items():
        found = store.get(key) if store is not None else None
        if found is None:
            todo.append(group[0])
            continue
        rec = Record(
            group[0],
            found["summary"],
            found["status"],
            found["reason"],
            float(found["wall_s"]),
            None,
            cached=True,
        )
        add(key, rec, cached=True)
    if todo:
        print(f"held-out confirmation: {len(tasks)} runs, {len(todo)} to compute", file=sys.stderr)
    try:
        for done, (task, rec) in enumerate(execute(todo, jobs, run_task), start=1):
            progress(done, len(todo), f"{task.fig_id} (held-out): {task.label}, seed {task.seed}")
            add(task.identity["key"], rec, cached=False)
    finally:
        if todo:
            print(file=sys.stderr)
    return out


def shared_runs(tasks: Sequence[Task]) -> dict[str, dict[str, list[str]]]:
    """Per entry and label, the runs of *other* entries with the same identity
    (``{"fig9a": {"PMOLOC": ["fig5: A", ...]}}``), from the tasks' identities: one set of
    runs, computed once, judged by several figures. Runs shared at some seeds only (entries
    of different seed counts) are named with those seeds: ``"fig3b: σc=0.1 (seeds 0-4)"``."""
    by_key: dict[str, list[tuple[str, str, int]]] = {}
    count: dict[tuple[str, str], int] = {}
    for t in tasks:
        by_key.setdefault(t.identity["key"], []).append((t.fig_id, t.label, t.seed))
        count[(t.fig_id, t.label)] = count.get((t.fig_id, t.label), 0) + 1
    seen: dict[tuple[str, str], dict[tuple[str, str], set[int]]] = {}
    for members in by_key.values():
        for fid, label, seed in members:
            for other, other_label, _ in members:
                if other != fid:
                    mine = seen.setdefault((fid, label), {})
                    mine.setdefault((other, other_label), set()).add(seed)
    out: dict[str, dict[str, list[str]]] = {}
    for (fid, label), others in seen.items():
        names = []
        for (other, other_label), seeds in others.items():
            part = "" if len(seeds) == count[(fid, label)] else f" (seeds {_seeds_text(seeds)})"
            names.append(f"{other}: {other_label}{part}")
        out.setdefault(fid, {})[label] = names
    return out


def _seeds_text(seeds: set[int]) -> str:
    s = sorted(seeds)
    if s == list(range(s[0], s[-1] + 1)):
        return f"{s[0]}-{s[-1]}" if len(s) > 1 else str(s[0])
    return ",".join(map(str, s))


SMOKE_SEEDS = 2  #: a smoke figure's seeds unless ``seeds=`` says otherwise


def _resolved(cfg) -> dict:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(cfg, resolve=True)


def _same_run(a: Task, b: Task) -> bool:
    return (a.fig_id, a.label, a.seed) == (b.fig_id, b.label, b.seed)


def _write_cached_summary(task: Task, summary: dict) -> None:
    """A run read from the cache still leaves its ``summary.json`` where the figure's runs go."""
    from pmoloc.tracking.tracker import strict_json

    try:
        path = Path(task.out_dir)
        path.mkdir(parents=True, exist_ok=True)
        (path / "summary.json").write_text(strict_json(summary))
    except OSError:  # the figure's report does not need it
        pass


def add_conf_files(dep: dict, choices: dict[str, str]) -> None:
    from pmoloc.tracking import runcache

    for rel in runcache.conf_files(choices, CONF_DIR):
        dep["conf"][rel] = runcache.conf_hash(rel)
