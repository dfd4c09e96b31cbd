"""A run's figures: :func:`tracking_figure` (angle, pressure and command, iteration errors) and
:func:`model_figure` (the dynamics model's one-step scores), laid out once when built for
:data:`SAVE_DPI` (no layout engine: ``savefig`` draws once)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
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

SAVE_DPI = 120  #: a run's figures' dpi (:meth:`pmoloc.tracking.tracker.RunTracker.log_figure`)
PAD_PT = 3.0  #: space at the figure's edges and around decorations, points (as constrained's)
ROW_GAP = 0.01  #: extra space between two rows, a fraction of the figure height (likewise)


def _column_layout(
    fig: Figure, axes: Sequence[Axes], ratios: Sequence[float], title: Any = None
) -> None:
    """Place one column of axes (heights in ``ratios``), their decorations and the legends
    right of them inside the figure, as ``layout="constrained"`` would, in one measuring pass.

    Constrained layout measures every artist twice at each draw and ``savefig`` draws twice
    with it (most of a figure's cost); this measures what sets the margins once,
    when the figure is built: the legends (right), the y tick labels and labels at the axes'
    final heights (left: the y ticks made here are the ones drawn), the x labels, the title and
    one line of tick labels (heights). The axes share their width (aligned like a gridspec
    column). Call it once everything is drawn on the axes; the positions are figure fractions,
    so a figure saved at another dpi keeps them.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    width, height = fig.bbox.width, fig.bbox.height
    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)  # its renderer, kept: a PNG at this dpi reuses it (and its text sizes)
    renderer = fig.canvas.get_renderer()
    pt = fig.dpi / 72.0
    pad = PAD_PT * pt
    sample = Text(0, 0, "0123456789", fontsize=matplotlib.rcParams["xtick.labelsize"])
    sample.set_figure(fig)
    tick_h = sample.get_window_extent(renderer).height
    tick_len = max(matplotlib.rcParams["xtick.major.size"], 0.0) * pt

    def below(ax: Axes) -> float:  # x ticks, their labels and the x label under the axes
        size = tick_len
        if ax.xaxis.get_tick_params(which="major").get("labelbottom", True):
            size += matplotlib.rcParams["xtick.major.pad"] * pt + tick_h
        if ax.get_xlabel():
            label = ax.xaxis.label.get_window_extent(renderer).height
            size += matplotlib.rcParams["axes.labelpad"] * pt + label
        return size

    top = pad + tick_h / 2  # the top y tick label reaches above its axes by half its height
    if title is not None:
        title.set_y(1.0 - pad / height)
        title.set_va("top")
        top += title.get_window_extent(renderer).height + pad
    gaps = [below(ax) for ax in axes]
    between = 2 * pad + ROW_GAP * height + tick_h / 2
    free = height - top - sum(gaps) - pad - between * (len(axes) - 1)
    heights = [free * r / sum(ratios) for r in ratios]
    # provisional widths (the default subplot margins); only the heights set the y ticks
    left, right = 0.125 * width, 0.1 * width
    y = height - top
    for ax, h, gap in zip(axes, heights, gaps, strict=True):
        ax.set_position([left / width, (y - h) / height, 1 - (left + right) / width, h / height])
        y -= h + gap + between
    need_left, need_right = pad, pad
    for ax in axes:
        x0, x1 = ax.bbox.x0, ax.bbox.x1
        need_left = max(need_left, x0 - ax.yaxis.get_tightbbox(renderer).x0 + pad)
        legend = ax.get_legend()
        if legend is not None:
            need_right = max(need_right, legend.get_window_extent(renderer).x1 - x1 + pad)
        else:
            need_right = max(need_right, tick_h + pad)  # half an x tick label beyond the axes
    for ax in axes:
        box = ax.get_position()
        ax.set_position(
            [need_left / width, box.y0, 1 - (need_left + need_right) / width, box.height]
        )


def _iteration_starts(t: np.ndarray, iteration: ArrayLike | None) -> np.ndarray:
    """Times at which a new iteration starts (excluding the first), for boundary lines."""
    if iteration is None:
        return np.empty(0)
    it = series("iteration", iteration, t.size)
    return t[1:][np.diff(it) != 0]


def _error_panel(ax: Axes, errors: np.ndarray, label: str | None) -> None:
    """Per-iteration error as line + markers at iterations 0..n-1 (integer ticks)."""
    ax.plot(np.arange(errors.size), errors, marker="o", label=label)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


@styled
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
        errors: one iteration error (eq. 12, deg) per iteration, at x = 0..n-1.
        title: figure title.
        iteration: optional ``T`` iteration indices; iteration boundaries are then marked.

    Returns:
        The figure, with three axes (angle, pressure, error).

    Raises:
        ValueError: if the series do not all have the length of ``t``.
    """
    t_arr = series("t", t)
    n = t_arr.size
    r, theta = series("reference", reference, n), series("angle", angle, n)
    p, u_arr = series("pressure", pressure, n), series("u", u, n)
    e = series("errors", errors)

    fig = Figure(figsize=(9.0, 8.0), dpi=SAVE_DPI)
    ratios = [3, 2, 2]
    ax_angle, ax_p, ax_e = fig.subplots(3, 1, gridspec_kw={"height_ratios": ratios})
    ax_p.sharex(ax_angle)
    starts = _iteration_starts(t_arr, iteration)
    if starts.size:  # one collection per panel, not a line per iteration (a long run has 100s)
        for ax in (ax_angle, ax_p):
            ax.vlines(
                starts,
                0,
                1,
                transform=ax.get_xaxis_transform(),
                colors="0.8",
                linewidth=0.8,
                zorder=0,
            )

    ax_angle.plot(t_arr, r, "k--", linewidth=1.2, label="reference", zorder=3)
    ax_angle.plot(t_arr, theta, color=colour(0), linewidth=1.4, label="measured angle")
    style_axes(ax_angle, "time (s)", "bending angle (°)")
    outside_legend(ax_angle)

    ax_p.plot(t_arr, p, color=colour(1), linewidth=1.2, label="measured pressure")
    ax_p.step(t_arr, u_arr, where="post", color=colour(2), linewidth=1.0, label="command u")
    style_axes(ax_p, "time (s)", "pressure (kPa)")
    outside_legend(ax_p)

    mean = f"mean {np.mean(e):.2f}°" if e.size else "no iterations"
    _error_panel(ax_e, e, f"iteration error ({mean})")
    style_axes(ax_e, "iteration", "RMS tracking error (°)")
    ax_e.set_ylim(bottom=0.0)
    outside_legend(ax_e)

    _column_layout(fig, [ax_angle, ax_p, ax_e], ratios, fig.suptitle(title) if title else None)
    return fig


def _labelled(name: str, values: ArrayLike | Mapping[str, ArrayLike], n: int) -> dict:
    """``values`` as label -> ``n`` samples (a bare array becomes the one series ``name``)."""
    if isinstance(values, Mapping):
        return {label: series(f"{name}.{label}", v, n) for label, v in values.items()}
    return {name: series(name, values, n)}


@styled
def model_figure(
    iterations: ArrayLike,
    nlpd: ArrayLike | Mapping[str, ArrayLike],
    rmse: ArrayLike | Mapping[str, ArrayLike],
    coverage: ArrayLike | Mapping[str, ArrayLike],
    *,
    predicted_sd: Mapping[str, ArrayLike] | None = None,
    nominal: float = 0.95,
    title: str = "",
) -> Figure:
    """The dynamics model's one-step prediction scores per iteration
    (:mod:`pmoloc.analysis.diagnostics`):
    coverage of the central 95 % interval (the nominal level dashed), RMSE, NLPD.

    Each score is one series or several (label -> values, e.g. angle, pressure, both), each
    with one value per iteration.

    Args:
        iterations: ``K`` iteration numbers (the x axis; MLflow's ``step``).
        nlpd: ``K`` negative log predictive densities (nats).
        rmse: ``K`` RMS errors of the predictive mean (physical units; say which in the labels).
        coverage: ``K`` empirical coverages of the 95 % predictive interval, in [0, 1].
        predicted_sd: label -> ``K`` RMS predictive standard deviations, drawn dashed in the
            colour of the RMSE series of the same label (for a calibrated model they match);
            a label without an RMSE series is not drawn.
        nominal: the interval's nominal level, drawn as a dashed line on the coverage panel.
        title: figure title.

    Returns:
        The figure, with three axes (coverage, RMSE, NLPD); legends right of the axes.

    Raises:
        ValueError: if a series does not have one value per iteration.
    """
    it = series("iterations", iterations)
    n = it.size

    fig = Figure(figsize=(9.0, 7.5), dpi=SAVE_DPI)
    ax_c, ax_r, ax_n = fig.subplots(3, 1, sharex=True)
    ax_c.axhline(
        nominal, color="k", linestyle="--", linewidth=1.0, label=f"nominal {100 * nominal:g} %"
    )
    for k, (label, v) in enumerate(_labelled("coverage", coverage, n).items()):
        ax_c.plot(it, v, marker="o", color=colour(k), label=label)
    ax_c.set_ylim(-0.02, 1.02)
    style_axes(ax_c, "", "coverage of the 95 % interval")
    sd = {} if predicted_sd is None else _labelled("predicted_sd", predicted_sd, n)
    for k, (label, v) in enumerate(_labelled("rmse", rmse, n).items()):
        ax_r.plot(it, v, marker="o", color=colour(k), label=f"RMSE {label}")
        if label in sd:
            ax_r.plot(it, sd[label], linestyle="--", color=colour(k), label=f"predicted sd {label}")
    ax_r.set_ylim(bottom=0.0)
    style_axes(ax_r, "", "one-step error")
    for k, (label, v) in enumerate(_labelled("nlpd", nlpd, n).items()):
        ax_n.plot(it, v, marker="o", color=colour(k), label=label)
    style_axes(ax_n, "iteration", "NLPD (nats)")
    ax_n.xaxis.set_major_locator(MaxNLocator(integer=True))
    for ax in (ax_c, ax_r, ax_n):
        outside_legend(ax)
    _column_layout(fig, [ax_c, ax_r, ax_n], [1, 1, 1], fig.suptitle(title) if title else None)
    return fig
