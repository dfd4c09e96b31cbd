"""Reading a figure's rows: one metric of a run over seeds, per-iteration values, censored
iterations to an event, and a label as a file name."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from experiments.figures.types import Row, Rows


def values(rows: Rows, label: str, key: str) -> np.ndarray:
    """One per-run metric of ``label`` over seeds (``None`` -> NaN)."""
    return np.array([math.nan if r.get(key) is None else float(r[key]) for r in rows[label]])


def per_seed(rows: Rows, label: str, fn: Callable[[Row], float]) -> np.ndarray:
    """``fn(row)`` of ``label`` over seeds."""
    return np.array([float(fn(r)) for r in rows[label]])


def event_times(rows: Rows, label: str, key: str) -> tuple[list[int | None], list[int]]:
    """Iterations to ``key`` (``converged_iteration``/``sustained_iteration``) of ``label``
    over seeds as censored data for :func:`pmoloc.analysis.verdicts.logrank_evidence`: the
    0-based iteration of the event (``None``: not within the run) and each run's length."""
    return (
        [None if r.get(key) is None else int(r[key]) for r in rows[label]],
        [len(r["iterations"]) for r in rows[label]],
    )


def slug(label: str) -> str:
    """A label as a file and metric name: ``"PILCO, cost width 0.1"`` ->
    ``PILCO__cost_width_0_1``."""
    return "".join(ch if ch.isalnum() else "_" for ch in label).strip("_")


def iteration_values(row: Row, key: str) -> np.ndarray:
    """``key`` of each iteration of a run (``None`` or missing -> NaN)."""
    its = row.get("iterations") or []
    return np.array([math.nan if it.get(key) is None else float(it[key]) for it in its])


def run_mean(row: Row, key: str) -> float:
    """The mean of ``key`` over a run's iterations that define it (NaN if none does)."""
    x = iteration_values(row, key)
    x = x[np.isfinite(x)]
    return float(np.mean(x)) if x.size else math.nan
