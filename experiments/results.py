"""What passes from the runner (:mod:`experiments.runner`) to the reports
(:mod:`experiments.reports`): a run's :class:`Task` and :class:`Record`, a finished figure's
:class:`FigureResult`, and a figure's dependency record (``<id>/depends.json``: what its report
rests on, checked by ``python -m experiments check-reports``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from experiments.figures import Claim, Figure

if TYPE_CHECKING:
    from pmoloc.tracking.runcache import Identity


@dataclass(frozen=True)
class Task:
    """One run of a figure: a label at a seed, with its resolved config and identity."""

    fig_id: str
    label: str
    overrides: tuple[str, ...]
    seed: int
    out_dir: str
    parent_run_id: str
    keep_series: bool  #: return the trajectory (the figure's first seed: drawn)
    config: dict | None = None  #: the resolved config (``None``: composed by the worker)
    identity: dict | None = None  #: :meth:`pmoloc.tracking.runcache.Identity.as_dict`
    cache_dir: str | None = None  #: store the finished run there (``None``: no cache)


@dataclass
class Record:
    """What a run returned: its summary (``summary.json`` + ``step_duration_s``) and status."""

    task: Task
    summary: dict[str, Any]
    status: str
    reason: str
    wall_s: float  #: the run's wall time, set-up and logging included
    series: dict[str, np.ndarray] | None = None
    cached: bool = False  #: read from the run cache, not computed now
    shared: bool = False  #: computed now for another figure's identical run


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
    depends: dict[str, Any] = field(default_factory=dict)  #: what its runs rest on
    hits: int = 0  #: runs read from the cache
    #: label -> the runs of other entries (``"fig9a: PMOLOC"``) with the same identity
    shared: dict[str, list[str]] = field(default_factory=dict)
    shared_scope: tuple[str, ...] = ()  #: the entries the sharing was computed among
    walls: dict[str, float] = field(default_factory=dict)  #: run identity -> recorded wall (s)
    cached_keys: frozenset[str] = frozenset()  #: identities of the runs read from the cache
    #: a study's held-out confirmation (:class:`experiments.studies.Confirmation`)
    confirmation: Any = None
    held_rows: dict[str, list[dict]] = field(default_factory=dict)  #: its runs, label -> seeds


def new_depends(fig: Figure, seeds: int, overrides: list[str], smoke: bool) -> dict:
    """The dependency record of a figure about to run (filled by :func:`add_identity`);
    ``overrides``: those that change runs (not where they are logged, ``mlflow.*``)."""
    from pmoloc.tracking import runcache

    return {
        "format": runcache.FORMAT,
        "figure": figure_hash(fig),
        "seeds": seeds,
        "overrides": overrides,
        "smoke": smoke,
        "modules": {},
        "conf": {},
        "data": {},
        "code": {m: runcache.module_hash(m) for m in runcache.closure(REPORT_CODE)},
        "environment": runcache.environment(),
        "runs": {},
    }


#: the code that turns runs into a report (claims, tables, drawings) and composes the runs
REPORT_CODE = (
    "experiments.reports",
    "experiments.results",
    "experiments.runner",
    "experiments.figures",
    "experiments.studies",
    "pmoloc.analysis.plots",
)


def figure_hash(fig: Figure) -> str:
    """The hash of what a figure runs: its labels and overrides (its code is in ``code``)."""
    text = json.dumps(
        [fig.id, [list(map(str, r)) for r in fig.runs], list(fig.common)], default=str
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def add_identity(dep: dict, label: str, ident: Identity) -> None:
    """Add one run's identity (its modules, data files and key) to a figure's record."""
    dep["modules"].update(ident.modules)
    dep["data"].update(ident.data)
    dep["runs"].setdefault(label, []).append(ident.key)
