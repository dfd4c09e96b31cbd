"""Figures over seeds and conditions: :func:`seeds_figure` (representative runs and the
per-iteration error's mean and 95 % band over seeds) and :func:`heatmap_figure` (a study's
conditions with their estimates, CIs and verdicts)."""

from __future__ import annotations

import textwrap
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from pmoloc.analysis.plots.style import (
    ArrayLike,
    colour,
    outside_legend,
    series,
    style_axes,
    styled,
)


@styled
def seeds_figure(
    runs: Mapping[str, Mapping[str, Any]],
    errors: Mapping[str, ArrayLike],
    *,
    title: str = "",
    panels: bool = False,
    seed_label: str = "seed 0",
    pressure: bool = False,
    blocked_above: float | None = None,
) -> Figure:
    """Runs over seeds: one representative trajectory each, and the per-iteration error as the
    mean over seeds with its 95 % confidence band (Student t,
    :func:`pmoloc.analysis.stats.describe`).

    Args:
        runs: label -> the representative run (``t`` s, ``angle`` deg, optional ``reference``).
        errors: label -> ``S x I`` iteration errors (deg), one row per seed (NaN-padded).
        title: figure title.
        panels: one angle panel per run (else the runs are overlaid on one).
        seed_label: which seed the trajectories show, for the axis label.
        pressure: add a panel of the measured pressure and the command ``u`` (kPa) of each
            run (``pressure`` and ``u`` in ``runs``).
        blocked_above: shade the angles above this one (deg) as the blocked region (Fig. 8).

    Returns:
        The figure: angle panel(s) above, then the pressure panel, then the error panel.
    """
    from pmoloc.analysis.stats import describe

    if not runs:
        raise ValueError("runs must contain at least one labelled run")
    n_angle = len(runs) if panels else 1
    ratios = [3] * n_angle + [2] * pressure + [2.5]
    fig = Figure(figsize=(9.0, 0.85 * sum(ratios) + 0.4), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(ratios), 1, gridspec_kw={"height_ratios": ratios}))
    angle_axes, ax_e = axes[:n_angle], axes[-1]
    for k, (label, run) in enumerate(runs.items()):
        ax = angle_axes[k if panels else 0]
        t_arr = series(f"{label}.t", run["t"])
        if run.get("reference") is not None and (panels or k == 0):
            ref = series(f"{label}.reference", run["reference"], t_arr.size)
            ax.plot(t_arr, ref, "k--", linewidth=1.1, label="reference", zorder=3)
        ax.plot(
            t_arr,
            series(f"{label}.angle", run["angle"], t_arr.size),
            color=colour(k),
            linewidth=1.3,
            label=label,
        )
        if blocked_above is not None and (panels or k == 0):
            ax.set_ylim(bottom=min(ax.get_ylim()[0], 0.0))  # the free range below the block too
            ax.axhspan(
                blocked_above,
                ax.get_ylim()[1],
                color="0.85",
                zorder=0,
                label=f"blocked (contact above {blocked_above:g}°)",
            )
        style_axes(ax, "time (s)", f"angle (°), {seed_label}")
        outside_legend(ax)
        if pressure:
            ax_p = axes[n_angle]
            ax_p.plot(
                t_arr,
                series(f"{label}.pressure", run["pressure"], t_arr.size),
                color=colour(k),
                label=f"{label}: pressure",
            )
            ax_p.step(
                t_arr,
                series(f"{label}.u", run["u"], t_arr.size),
                where="post",
                color=colour(k),
                linestyle=":",
                label=f"{label}: command u",
            )
            style_axes(ax_p, "time (s)", f"pressure (kPa), {seed_label}")
            outside_legend(ax_p)
    for k, (label, e) in enumerate(errors.items()):
        e = np.atleast_2d(np.asarray(e, dtype=float))
        it = np.arange(e.shape[1])
        cols = [describe(e[:, j]) for j in range(e.shape[1])]
        mean = np.array([c.mean for c in cols])
        n = max((c.n for c in cols), default=0)
        ax_e.plot(it, mean, marker="o", color=colour(k), label=f"{label} (mean of {n} seeds)")
        ax_e.fill_between(
            it,
            [c.ci_low for c in cols],
            [c.ci_high for c in cols],
            color=colour(k),
            alpha=0.2,
            linewidth=0,
        )
    ax_e.xaxis.set_major_locator(MaxNLocator(integer=True))
    style_axes(ax_e, "iteration", "RMS error (°), 95 % CI")
    ax_e.set_ylim(bottom=0.0)
    outside_legend(ax_e)
    if title:
        fig.suptitle(title)
    return fig


@styled
def heatmap_figure(
    rows: Sequence[str],
    cols: Sequence[str],
    estimate: ArrayLike,
    ci_low: ArrayLike,
    ci_high: ArrayLike,
    verdicts: Sequence[Sequence[str]],
    *,
    title: str = "",
    what: str = "",
    row_name: str = "",
    col_name: str = "",
    favourable: str = "less",
) -> Figure:
    """A study's conditions: one cell per (row, column) condition, coloured by the estimate
    of its test (faded where its 95 % CI includes no effect), annotated with the estimate,
    its CI and the verdict.

    Args:
        rows, cols: the condition labels of the two swept axes (``R`` and ``C``).
        estimate, ci_low, ci_high: shape ``(R, C)``: the test's estimate and 95 % CI per
            condition (NaN: no estimate, drawn grey).
        verdicts: ``R x C`` verdict words (``reproduced`` / ``contradicted`` / ...).
        title: figure title; what: the estimate in words with units (the colour bar's label).
        row_name, col_name: the axes' names.
        favourable: the sign of the estimate under which the claim holds (``"less"``: below
            0); that side is drawn blue, the other red, so a reader sees where it holds.
    """
    from matplotlib.colors import TwoSlopeNorm

    est = np.asarray(estimate, dtype=float)
    lo, hi = np.asarray(ci_low, dtype=float), np.asarray(ci_high, dtype=float)
    if est.shape != (len(rows), len(cols)) or lo.shape != est.shape or hi.shape != est.shape:
        raise ValueError(f"estimate and CIs must have shape ({len(rows)}, {len(cols)})")
    fig = Figure(figsize=(1.9 * len(cols) + 3.2, 0.75 * len(rows) + 1.8), layout="constrained")
    ax = fig.subplots()
    span = np.nanmax(np.abs(est)) if np.isfinite(est).any() else 1.0
    span = span if span > 0 else 1.0
    cmap = matplotlib.colormaps["RdBu_r" if favourable == "less" else "RdBu"].with_extremes(
        bad="0.85"
    )
    decided = np.array([[v in ("reproduced", "contradicted") for v in row] for row in verdicts])
    image = ax.imshow(
        np.ma.masked_invalid(est),
        cmap=cmap,
        aspect="auto",
        norm=TwoSlopeNorm(0.0, -span, span),
        alpha=np.where(decided, 1.0, 0.35),
    )
    marks = {"reproduced": "claim holds", "contradicted": "reversed"}
    for i in range(len(rows)):
        for j in range(len(cols)):
            if not np.isfinite(est[i, j]):
                text = "–"
            else:
                text = f"{est[i, j]:.2f}\n[{lo[i, j]:.2f}, {hi[i, j]:.2f}]"
                mark = marks.get(verdicts[i][j])
                text += f"\n{mark}" if mark else ""
            strong = decided[i, j] and abs(est[i, j]) > 0.6 * span
            ax.text(
                j,
                i,
                text,
                ha="center",
                va="center",
                fontsize=7.5,
                color="white" if strong else "black",
                fontweight="bold" if verdicts[i][j] in marks else "normal",
            )
    ax.set_xticks(range(len(cols)), list(cols))
    ax.set_yticks(range(len(rows)), list(rows))
    ax.set_xlabel(col_name)
    ax.set_ylabel(row_name)
    ax.grid(False)
    fig.colorbar(image, ax=ax, label=textwrap.fill(what, 40), shrink=0.9)
    if title:
        fig.suptitle(textwrap.fill(title, 80))
    return fig
