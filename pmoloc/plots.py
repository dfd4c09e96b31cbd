"""Figures of a run and of a comparison of runs (matplotlib, headless).

The functions build :class:`matplotlib.figure.Figure` objects directly, without pyplot's
global figure manager, and never show them: the caller logs a figure with
``mlflow.log_figure`` (or ``fig.savefig``) and closes it (``plt.close(fig)`` is harmless).
Importing this module selects the non-interactive Agg backend unless pyplot is already in
use, so an interactive session keeps its own backend.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib

if "matplotlib.pyplot" not in sys.modules:  # do not switch a backend that is already in use
    matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

ArrayLike = np.ndarray | Sequence[float]


def _series(name: str, values: ArrayLike, length: int | None = None) -> np.ndarray:
    """Return ``values`` as a 1-D float array, checking its length against ``length``."""
    arr = np.asarray(values, dtype=float).ravel()
    if length is not None and arr.size != length:
        raise ValueError(f"{name} must have {length} samples like t, got {arr.size}")
    return arr


def _style(ax: Axes, xlabel: str, ylabel: str) -> None:
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)


def _iteration_starts(t: np.ndarray, iteration: ArrayLike | None) -> np.ndarray:
    """Times at which a new iteration starts (excluding the first), for boundary lines."""
    if iteration is None:
        return np.empty(0)
    it = _series("iteration", iteration, t.size)
    return t[1:][np.diff(it) != 0]


def _error_panel(ax: Axes, errors: np.ndarray, label: str | None) -> None:
    """Per-iteration error as line + markers at iterations 1..n (integer ticks)."""
    ax.plot(np.arange(1, errors.size + 1), errors, marker="o", label=label)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def tracking_figure(
    t: ArrayLike,
    reference: ArrayLike,
    angle: ArrayLike,
    pressure: ArrayLike,
    u: ArrayLike,
    errors: ArrayLike,
    *,
    title: str = "",
    iteration: ArrayLike | None = None,
) -> Figure:
    """Three panels of one closed-loop run: angle, pressure and command, iteration errors.

    Args:
        t: ``T`` sample times (s).
        reference: ``T`` reference angles (deg), drawn dashed.
        angle: ``T`` measured angles (deg).
        pressure: ``T`` measured valve pressures (kPa).
        u: ``T`` pressure commands (kPa), drawn as a zero-order hold.
        errors: one iteration error (eq. 12, deg) per iteration, at x = 1..n.
        title: figure title.
        iteration: optional ``T`` iteration indices; iteration boundaries are then marked.

    Returns:
        The figure, with three axes (angle, pressure, error).

    Raises:
        ValueError: if the series do not all have the length of ``t``.
    """
    t_arr = _series("t", t)
    n = t_arr.size
    r, theta = _series("reference", reference, n), _series("angle", angle, n)
    p, u_arr = _series("pressure", pressure, n), _series("u", u, n)
    e = _series("errors", errors)

    fig = Figure(figsize=(8.0, 8.0), layout="constrained")
    ax_angle, ax_p, ax_e = fig.subplots(3, 1, gridspec_kw={"height_ratios": [3, 2, 2]})
    ax_p.sharex(ax_angle)
    for x in _iteration_starts(t_arr, iteration):
        for ax in (ax_angle, ax_p):
            ax.axvline(x, color="0.8", linewidth=0.8, zorder=0)

    ax_angle.plot(t_arr, r, "k--", linewidth=1.2, label="reference", zorder=3)
    ax_angle.plot(t_arr, theta, color="C0", linewidth=1.4, label="measured angle")
    _style(ax_angle, "time (s)", "bending angle (°)")
    ax_angle.legend(loc="best")

    ax_p.plot(t_arr, p, color="C1", linewidth=1.2, label="measured pressure")
    ax_p.step(t_arr, u_arr, where="post", color="C2", linewidth=1.0, label="command u")
    _style(ax_p, "time (s)", "pressure (kPa)")
    ax_p.legend(loc="best")

    mean = f"mean {np.mean(e):.2f}°" if e.size else "no iterations"
    _error_panel(ax_e, e, f"iteration error ({mean})")
    _style(ax_e, "iteration", "RMS tracking error (°)")
    ax_e.set_ylim(bottom=0.0)
    ax_e.legend(loc="best")

    if title:
        fig.suptitle(title)
    return fig


def comparison_figure(
    runs: Mapping[str, Mapping[str, Any]],
    *,
    title: str = "",
    reference_label: str = "reference",
) -> Figure:
    """Overlay several labelled runs: angle over time and per-iteration error (e.g. Fig. 9).

    Args:
        runs: label -> run, each with ``t`` (s), ``angle`` (deg), ``errors`` (deg, one per
            iteration) and optionally ``reference`` (deg). The reference is drawn once
            (dashed) from the first run that has one.
        title: figure title.
        reference_label: legend label of the reference.

    Returns:
        The figure, with two axes (angle, error).

    Raises:
        ValueError: if ``runs`` is empty, a run misses a key, or lengths differ.
    """
    if not runs:
        raise ValueError("runs must contain at least one labelled run")
    fig = Figure(figsize=(8.0, 6.5), layout="constrained")
    ax_angle, ax_e = fig.subplots(2, 1, gridspec_kw={"height_ratios": [3, 2]})
    reference_drawn = False
    for k, (label, run) in enumerate(runs.items()):
        missing = [key for key in ("t", "angle", "errors") if key not in run]
        if missing:
            raise ValueError(f"run {label!r} misses {missing}; expected t, angle, errors")
        t_arr = _series(f"{label}.t", run["t"])
        if run.get("reference") is not None and not reference_drawn:
            r = _series(f"{label}.reference", run["reference"], t_arr.size)
            ax_angle.plot(t_arr, r, "k--", linewidth=1.2, label=reference_label, zorder=3)
            reference_drawn = True
        theta = _series(f"{label}.angle", run["angle"], t_arr.size)
        ax_angle.plot(t_arr, theta, color=f"C{k}", linewidth=1.3, label=label)
        e = _series(f"{label}.errors", run["errors"])
        mean = f" (mean {np.mean(e):.2f}°)" if e.size else ""
        _error_panel(ax_e, e, f"{label}{mean}")
    _style(ax_angle, "time (s)", "bending angle (°)")
    ax_angle.legend(loc="best")
    _style(ax_e, "iteration", "RMS tracking error (°)")
    ax_e.set_ylim(bottom=0.0)
    ax_e.legend(loc="best")
    if title:
        fig.suptitle(title)
    return fig


def _outside_legend(ax: Axes) -> None:
    """A legend right of the axes, never over the data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)


def seeds_figure(
    runs: Mapping[str, Mapping[str, Any]],
    errors: Mapping[str, ArrayLike],
    *,
    title: str = "",
    panels: bool = False,
    seed_label: str = "seed 0",
) -> Figure:
    """Runs over seeds: one representative trajectory each, and the per-iteration error as the
    mean over seeds with its 95 % confidence band (Student t, :func:`pmoloc.stats.describe`).

    Args:
        runs: label -> the representative run (``t`` s, ``angle`` deg, optional ``reference``).
        errors: label -> ``S x I`` iteration errors (deg), one row per seed (NaN-padded).
        title: figure title.
        panels: one angle panel per run (else the runs are overlaid on one).
        seed_label: which seed the trajectories show, for the axis label.

    Returns:
        The figure: angle panel(s) above, the error panel below.
    """
    from pmoloc.stats import describe

    if not runs:
        raise ValueError("runs must contain at least one labelled run")
    n_angle = len(runs) if panels else 1
    fig = Figure(figsize=(9.0, 2.4 * n_angle + 2.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(n_angle + 1, 1, gridspec_kw={
        "height_ratios": [3] * n_angle + [2.5]}))  # fmt: skip
    angle_axes, ax_e = axes[:-1], axes[-1]
    for k, (label, run) in enumerate(runs.items()):
        ax = angle_axes[k if panels else 0]
        t_arr = _series(f"{label}.t", run["t"])
        if run.get("reference") is not None and (panels or k == 0):
            ref = _series(f"{label}.reference", run["reference"], t_arr.size)
            ax.plot(t_arr, ref, "k--", linewidth=1.1, label="reference", zorder=3)
        ax.plot(t_arr, _series(f"{label}.angle", run["angle"], t_arr.size), color=f"C{k}",
                linewidth=1.3, label=label)  # fmt: skip
        _style(ax, "time (s)", f"angle (°), {seed_label}")
        _outside_legend(ax)
    for k, (label, e) in enumerate(errors.items()):
        e = np.atleast_2d(np.asarray(e, dtype=float))
        it = np.arange(1, e.shape[1] + 1)
        cols = [describe(e[:, j]) for j in range(e.shape[1])]
        mean = np.array([c.mean for c in cols])
        n = max((c.n for c in cols), default=0)
        ax_e.plot(it, mean, marker="o", color=f"C{k}", label=f"{label} (mean of {n} seeds)")
        ax_e.fill_between(it, [c.ci_low for c in cols], [c.ci_high for c in cols],
                          color=f"C{k}", alpha=0.2, linewidth=0)  # fmt: skip
    ax_e.xaxis.set_major_locator(MaxNLocator(integer=True))
    _style(ax_e, "iteration", "RMS error (°), 95 % CI")
    ax_e.set_ylim(bottom=0.0)
    _outside_legend(ax_e)
    if title:
        fig.suptitle(title)
    return fig
