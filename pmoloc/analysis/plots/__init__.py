"""Figures of a run and of runs over seeds, in one style (:mod:`~pmoloc.analysis.plots.style`).

The functions build :class:`matplotlib.figure.Figure` objects directly, without pyplot's
global figure manager, and never show them: the caller logs a figure with
``mlflow.log_figure`` (or ``fig.savefig``). Iterations are counted from 0 as everywhere else.
"""

from pmoloc.analysis.plots.runs import SAVE_DPI, model_figure, tracking_figure
from pmoloc.analysis.plots.style import PALETTE, STYLE, colour, styled
from pmoloc.analysis.plots.sweeps import heatmap_figure, seeds_figure

__all__ = [
    "PALETTE",
    "SAVE_DPI",
    "STYLE",
    "colour",
    "heatmap_figure",
    "model_figure",
    "seeds_figure",
    "styled",
    "tracking_figure",
]
