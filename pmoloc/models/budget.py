"""The data budget of long runs (``GPConfig.max_points``, ``hyper_points``): which of the
transitions a fit keeps, and which of those the hyperparameters are learned on. Both choices
depend on the inputs and row numbers only, never on the targets (docs/method.md)."""

from __future__ import annotations

import numpy as np


def stable_sample(rows: np.ndarray, k: int) -> np.ndarray:
    """Positions (sorted) of ``k`` of the data rows numbered ``rows``: those with the smallest
    pseudo-random priority, a fixed hash of the row number (a bottom-k sample). The choice
    is uniformly random, independent of the values (so perturbing the data cannot change it)
    and stable as data arrive: a row, once chosen, stays until rows of lower priority outnumber
    it, so consecutive warm-started refits see nearly the same points."""
    z = np.asarray(rows, dtype=np.uint64) + np.uint64(0x9E3779B97F4A7C15)  # splitmix64
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z ^= z >> np.uint64(31)
    return np.sort(np.argsort(z, kind="stable")[:k])


def budget_subset(Z: np.ndarray, budget: int, pool: np.ndarray | None = None) -> np.ndarray:
    """Indices (sorted) of ``budget`` rows of ``Z`` (``N x D``, oldest first): the newest
    ``budget // 2`` -- the model must follow the actuator as it changes -- plus a greedy
    farthest-point selection of the older rows, which covers the visited input space with
    as few points as possible (near-duplicates from holding a set-point go first).

    Args:
        pool: the older rows that may be picked (default all of them).
    """
    n_recent = budget // 2
    recent = np.arange(len(Z) - n_recent, len(Z))
    pool = np.arange(len(Z) - n_recent) if pool is None else np.asarray(pool)
    if len(pool) <= budget - n_recent:
        return np.sort(np.concatenate([pool, recent]))
    old = Z[pool]
    d = np.full(len(old), np.inf)
    sq_old = (old * old).sum(1)
    for chunk in np.array_split(Z[recent], max(1, n_recent // 256)):  # distance to the recent
        d2 = sq_old[:, None] + (chunk * chunk).sum(1)[None, :] - 2.0 * old @ chunk.T
        np.minimum(d, d2.min(1).clip(0.0), out=d)
    picks = np.empty(budget - n_recent, dtype=int)
    # a small pool (the streaming case): all pairwise distances at once, then each pick is
    # one row lookup (several times faster than recomputing a row per pick)
    pair = None
    if len(old) <= 2048:
        pair = (sq_old[:, None] + sq_old[None, :] - 2.0 * old @ old.T).clip(0.0)
    for k in range(len(picks)):
        j = int(d.argmax())
        picks[k] = j
        np.minimum(d, pair[j] if pair is not None else ((old - old[j]) ** 2).sum(1), out=d)
        d[j] = -1.0
    return np.sort(np.concatenate([pool[picks], recent]))


class DataBudget:
    """The budget's memory between fits: the older rows the last selection kept.

    Attributes:
        archive: ``(start, rows, values)`` of the last selection -- rows before ``start``
            counted as older, the indices of the older rows kept and their inputs -- or
            ``None`` (no selection yet, or the last data fitted the budget).
    """

    def __init__(self, archive: tuple[int, np.ndarray, np.ndarray] | None = None) -> None:
        self.archive = archive

    def select(self, Z: np.ndarray, budget: int | None) -> np.ndarray | None:
        """Rows of ``Z`` (all data, oldest first) kept under ``budget`` (``None``: all).

        Streaming: when ``Z`` extends the data of the previous selection (the loop's case),
        only the older rows kept last time plus the rows that have aged out of the newest
        half since compete for the older half of the budget, so selection costs
        ``O(budget²)`` however long the run; on other data it selects from scratch.
        """
        if budget is None or len(Z) <= budget:
            self.archive = None
            return None
        start = len(Z) - budget // 2  # rows before ``start`` are "older"
        pool, prev = None, self.archive
        if prev is not None:
            prev_start, idx, rows = prev
            if prev_start <= start and np.array_equal(Z[idx], rows):
                pool = np.concatenate([idx, np.arange(prev_start, start)])
        keep = budget_subset(Z, budget, pool)
        old = keep[keep < start]
        self.archive = (start, old, Z[old])
        return keep
