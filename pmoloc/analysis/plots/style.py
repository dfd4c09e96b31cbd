"""The one style of every figure: the colour-blind-safe Okabe-Ito palette as the colour cycle,
font sizes and line widths (:data:`STYLE`, applied by :func:`styled`), legends outside the axes."""

from __future__ import annotations

import functools
from collections.abc import Sequence

import matplotlib
import numpy as np
from cycler import cycler
from matplotlib.axes import Axes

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


def series(name: str, values: ArrayLike, length: int | None = None) -> np.ndarray:
    """Return ``values`` as a 1-D float array, checking its length against ``length``."""
    arr = np.asarray(values, dtype=float).ravel()
    if length is not None and arr.size != length:
        raise ValueError(f"{name} must have {length} samples like t, got {arr.size}")
    return arr


def style_axes(ax: Axes, xlabel: str, ylabel: str) -> None:
    """Label the axes and draw the light grid."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)


def outside_legend(ax: Axes) -> None:
    """A legend right of the axes, never over the data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
