"""NARX inputs: the lagged states and commands that give the GP a memory of the actuator's
recent past (for its hysteresis; ``GPConfig.history``, docs/method.md)."""

from __future__ import annotations

import numpy as np


def lag_features(X: np.ndarray, U: np.ndarray, Y: np.ndarray, k: int) -> np.ndarray:
    """The NARX "state" of each transition: ``[x_t, x_{t-1}, u_{t-1}, …, x_{t-k}, u_{t-k}]``.

    ``X`` (``N x nx``), ``U`` (``N x nu``), ``Y`` (``N x nx``) are transitions in order,
    possibly several trajectories concatenated (the initial random samples, then the
    iterations): row ``t`` continues row ``t-1`` when ``X[t] == Y[t-1]``, else it starts a
    trajectory. A row's lags come from the previous rows of its trajectory; lags reaching
    before its start repeat the trajectory's first row ``(x_s, u_s)`` (the plant taken as at
    rest in that state under that command before it; for the first row itself, its own state
    and command). ``k = 0`` returns ``X`` itself.

    Returns:
        ``N x (nx + k (nx + nu))``.
    """
    if k == 0:
        return X
    X, U, Y = (np.asarray(a, float) for a in (X, U, Y))
    N = len(X)
    rows = np.arange(N)
    breaks = np.ones(N, bool)
    breaks[1:] = ~(X[1:] == Y[:-1]).all(1)
    start = np.maximum.accumulate(np.where(breaks, rows, 0))  # first row of each trajectory
    cols = [X]
    for j in range(1, k + 1):
        src = np.maximum(rows - j, start)
        cols += [X[src], U[src]]
    return np.hstack(cols)
