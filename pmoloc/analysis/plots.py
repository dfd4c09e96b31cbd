"""Figures of a run and of runs over seeds (matplotlib, headless), in one style.

Every figure is drawn inside :data:`STYLE` (font sizes, line widths, the colour-blind-safe
Okabe–Ito palette as the colour cycle), with legends outside the axes (never over the data)
and iterations counted from 0 as everywhere else (console, ``summary.json``, MLflow steps).

The functions build :class:`matplotlib.figure.Figure` objects directly, without pyplot's
global figure manager, and never show them: the caller logs a figure with
``mlflow.log_figure`` (or ``fig.savefig``) and closes it (``plt.close(fig)`` is harmless).
Importing this module selects the non-interactive Agg backend unless pyplot is already in
use, so an interactive session keeps its own backend.

A run's figures (:func:`tracking_figure`, :func:`model_figure`: two in every run, ~0.2 s each
with constrained layout) are laid out once, when built (:func:`_column_layout`), for
:data:`SAVE_DPI`; the figures over seeds and the heatmaps keep ``layout="constrained"``.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib

if "matplotlib.pyplot" not in sys.modules:  # do not switch a backend that is already in use
    matplotlib.use("Agg")

import functools  # noqa: E402
import textwrap  # noqa: E402

import numpy as np  # noqa: E402
from cycler import cycler  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

ArrayLike = np.ndarray | Sequence[float]

#: Okabe & Ito's colour-blind-safe palette (black last: the reference is drawn black, dashed)
PALETTE = ("#0072B2", "#E69F00", "#009E73", "#D55E00", "#CC79A7", "#56B4E9", "#F0E442")
STYLE = {
    "axes.prop_cycle": cycler(color=PALETTE),
    "font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9, "figure.titlesize": 11,
    "legend.fontsize": 8, "xtick.labelsize": 8, "ytick.labelsize": 8,
    "lines.linewidth": 1.4, "lines.markersize": 4, "axes.grid": True, "grid.alpha": 0.3,
}  # fmt: skip


def colour(k: int) -> str:
    """The ``k``-th colour of :data:`PALETTE` (explicit: ``"C<k>"`` would be resolved when the
    figure is saved, outside :data:`STYLE`)."""
    return PALETTE[k % len(PALETTE)]


def styled(fn):
    """Build the figure of ``fn`` inside :data:`STYLE` (the caller's rcParams are untouched)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with matplotlib.rc_context(STYLE):
            return fn(*args, **kwargs)

    return wrapper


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
    """Per-iteration error as line + markers at iterations 0..n-1 (integer ticks)."""
    ax.plot(np.arange(errors.size), errors, marker="o", label=label)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def _outside_legend(ax: Axes) -> None:
    """A legend right of the axes, never over the data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)


SAVE_DPI = (
    120  #: the dpi of a run's figures (:meth:`pmoloc.tracking.tracker.RunTracker.log_figure`)
)
PAD_PT = 3.0  #: space at the figure's edges and around decorations, points (as constrained's)
ROW_GAP = 0.01  #: extra space between two rows, a fraction of the figure height (likewise)


def _column_layout(fig: Figure, axes: Sequence[Axes], ratios: Sequence[float],
                   title: Any = None) -> None:  # fmt: skip
    """Place one column of axes (heights in ``ratios``), their decorations and the legends
    right of them inside the figure, as ``layout="constrained"`` would, in one measuring pass.

    Constrained layout measures every artist twice at each draw and ``savefig`` draws twice
    with it (~2/3 of a figure's cost, ~0.2 s a run); this measures what sets the margins once,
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
        ax.set_position([need_left / width, box.y0, 1 - (need_left + need_right) / width,
                         box.height])  # fmt: skip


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
    t_arr = _series("t", t)
    n = t_arr.size
    r, theta = _series("reference", reference, n), _series("angle", angle, n)
    p, u_arr = _series("pressure", pressure, n), _series("u", u, n)
    e = _series("errors", errors)

    fig = Figure(figsize=(9.0, 8.0), dpi=SAVE_DPI)
    ratios = [3, 2, 2]
    ax_angle, ax_p, ax_e = fig.subplots(3, 1, gridspec_kw={"height_ratios": ratios})
    ax_p.sharex(ax_angle)
    starts = _iteration_starts(t_arr, iteration)
    if starts.size:  # one collection per panel, not a line per iteration (a long run has 100s)
        for ax in (ax_angle, ax_p):
            ax.vlines(starts, 0, 1, transform=ax.get_xaxis_transform(), colors="0.8",
                      linewidth=0.8, zorder=0)  # fmt: skip

    ax_angle.plot(t_arr, r, "k--", linewidth=1.2, label="reference", zorder=3)
    ax_angle.plot(t_arr, theta, color=colour(0), linewidth=1.4, label="measured angle")
    _style(ax_angle, "time (s)", "bending angle (°)")
    _outside_legend(ax_angle)

    ax_p.plot(t_arr, p, color=colour(1), linewidth=1.2, label="measured pressure")
    ax_p.step(t_arr, u_arr, where="post", color=colour(2), linewidth=1.0, label="command u")
    _style(ax_p, "time (s)", "pressure (kPa)")
    _outside_legend(ax_p)

    mean = f"mean {np.mean(e):.2f}°" if e.size else "no iterations"
    _error_panel(ax_e, e, f"iteration error ({mean})")
    _style(ax_e, "iteration", "RMS tracking error (°)")
    ax_e.set_ylim(bottom=0.0)
    _outside_legend(ax_e)

    _column_layout(fig, [ax_angle, ax_p, ax_e], ratios, fig.suptitle(title) if title else None)
    return fig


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
        t_arr = _series(f"{label}.t", run["t"])
        if run.get("reference") is not None and (panels or k == 0):
            ref = _series(f"{label}.reference", run["reference"], t_arr.size)
            ax.plot(t_arr, ref, "k--", linewidth=1.1, label="reference", zorder=3)
        ax.plot(t_arr, _series(f"{label}.angle", run["angle"], t_arr.size), color=colour(k),
                linewidth=1.3, label=label)  # fmt: skip
        if blocked_above is not None and (panels or k == 0):
            ax.set_ylim(bottom=min(ax.get_ylim()[0], 0.0))  # the free range below the block too
            ax.axhspan(blocked_above, ax.get_ylim()[1], color="0.85", zorder=0,
                       label=f"blocked (contact above {blocked_above:g}°)")  # fmt: skip
        _style(ax, "time (s)", f"angle (°), {seed_label}")
        _outside_legend(ax)
        if pressure:
            ax_p = axes[n_angle]
            ax_p.plot(t_arr, _series(f"{label}.pressure", run["pressure"], t_arr.size),
                      color=colour(k), label=f"{label}: pressure")  # fmt: skip
            ax_p.step(t_arr, _series(f"{label}.u", run["u"], t_arr.size), where="post",
                      color=colour(k), linestyle=":", label=f"{label}: command u")  # fmt: skip
            _style(ax_p, "time (s)", f"pressure (kPa), {seed_label}")
            _outside_legend(ax_p)
    for k, (label, e) in enumerate(errors.items()):
        e = np.atleast_2d(np.asarray(e, dtype=float))
        it = np.arange(e.shape[1])
        cols = [describe(e[:, j]) for j in range(e.shape[1])]
        mean = np.array([c.mean for c in cols])
        n = max((c.n for c in cols), default=0)
        ax_e.plot(it, mean, marker="o", color=colour(k), label=f"{label} (mean of {n} seeds)")
        ax_e.fill_between(it, [c.ci_low for c in cols], [c.ci_high for c in cols],
                          color=colour(k), alpha=0.2, linewidth=0)  # fmt: skip
    ax_e.xaxis.set_major_locator(MaxNLocator(integer=True))
    _style(ax_e, "iteration", "RMS error (°), 95 % CI")
    ax_e.set_ylim(bottom=0.0)
    _outside_legend(ax_e)
    if title:
        fig.suptitle(title)
    return fig


def _labelled(name: str, values: ArrayLike | Mapping[str, ArrayLike], n: int) -> dict:
    """``values`` as label -> ``n`` samples (a bare array becomes the one series ``name``)."""
    if isinstance(values, Mapping):
        return {label: _series(f"{name}.{label}", v, n) for label, v in values.items()}
    return {name: _series(name, values, n)}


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
    it = _series("iterations", iterations)
    n = it.size

    def _colour(k: int) -> str:  # explicit: a "Ck" colour would resolve at draw time
        return PALETTE[k % len(PALETTE)]

    fig = Figure(figsize=(9.0, 7.5), dpi=SAVE_DPI)
    ax_c, ax_r, ax_n = fig.subplots(3, 1, sharex=True)
    ax_c.axhline(nominal, color="k", linestyle="--", linewidth=1.0,
                 label=f"nominal {100 * nominal:g} %")  # fmt: skip
    for k, (label, v) in enumerate(_labelled("coverage", coverage, n).items()):
        ax_c.plot(it, v, marker="o", color=_colour(k), label=label)
    ax_c.set_ylim(-0.02, 1.02)
    _style(ax_c, "", "coverage of the 95 % interval")
    sd = {} if predicted_sd is None else _labelled("predicted_sd", predicted_sd, n)
    for k, (label, v) in enumerate(_labelled("rmse", rmse, n).items()):
        ax_r.plot(it, v, marker="o", color=_colour(k), label=f"RMSE {label}")
        if label in sd:
            ax_r.plot(
                it, sd[label], linestyle="--", color=_colour(k), label=f"predicted sd {label}"
            )
    ax_r.set_ylim(bottom=0.0)
    _style(ax_r, "", "one-step error")
    for k, (label, v) in enumerate(_labelled("nlpd", nlpd, n).items()):
        ax_n.plot(it, v, marker="o", color=_colour(k), label=label)
    _style(ax_n, "iteration", "NLPD (nats)")
    ax_n.xaxis.set_major_locator(MaxNLocator(integer=True))
    for ax in (ax_c, ax_r, ax_n):
        _outside_legend(ax)
    _column_layout(fig, [ax_c, ax_r, ax_n], [1, 1, 1], fig.suptitle(title) if title else None)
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
    image = ax.imshow(np.ma.masked_invalid(est), cmap=cmap, aspect="auto",
                      norm=TwoSlopeNorm(0.0, -span, span),
                      alpha=np.where(decided, 1.0, 0.35))  # fmt: skip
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
            ax.text(j, i, text, ha="center", va="center", fontsize=7.5,
                    color="white" if strong else "black",
                    fontweight="bold" if verdicts[i][j] in marks else "normal")  # fmt: skip
    ax.set_xticks(range(len(cols)), list(cols))
    ax.set_yticks(range(len(rows)), list(rows))
    ax.set_xlabel(col_name)
    ax.set_ylabel(row_name)
    ax.grid(False)
    fig.colorbar(image, ax=ax, label=textwrap.fill(what, 40), shrink=0.9)
    if title:
        fig.suptitle(textwrap.fill(title, 80))
    return fig
