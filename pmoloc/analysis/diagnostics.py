"""Model diagnostics: how good were the dynamics model's one-step predictions? Their run means
and ``model.png``; the scores themselves are :mod:`pmoloc.models.scores` (a model operation,
used by the loop), re-exported here.

The definitions (NLPD, RMSE, coverage95, pred_sd) and the logged names are in
:mod:`pmoloc.models.scores` and docs/metrics.md. Per run: the means over iterations
(:data:`RUN_METRICS`, :func:`run_means`) and the figure (:func:`figure`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

# the scores themselves are a model operation, used by the loop; importable from here too
from pmoloc.models.scores import (
    METRICS,
    Z95,
    history_of,
    metrics_of_predictions,
    model_metrics,
    normalisation_of,
    one_step_scores,
    predict_transitions,
    predictor_of,
    score_transitions,
)

__all__ = [
    "METRICS",
    "RUN_METRICS",
    "Z95",
    "figure",
    "history_of",
    "metrics_of_predictions",
    "model_metrics",
    "normalisation_of",
    "one_step_scores",
    "predict_transitions",
    "predictor_of",
    "run_means",
    "score_transitions",
    "series",
]

#: the per-run means over iterations (``summary.json`` and MLflow): ``<headline>_mean``
RUN_METRICS = ("model_nlpd_mean", "model_rmse_deg_mean", "model_coverage95_mean")


def run_means(per_iteration: Sequence[Mapping[str, float] | None]) -> dict[str, float | None]:
    """The per-run means (:data:`RUN_METRICS`) over the iterations that have scores.

    Args:
        per_iteration: each iteration's :data:`METRICS` (``None`` where there are none).

    Returns:
        ``model_nlpd_mean``, ``model_rmse_deg_mean``, ``model_coverage95_mean``; ``None``
        each when no iteration has scores.
    """
    out: dict[str, float | None] = {}
    for name in RUN_METRICS:
        key = name.removesuffix("_mean")
        vals = [s[key] for s in per_iteration if s and math.isfinite(s.get(key, math.nan))]
        out[name] = float(np.mean(vals)) if vals else None
    return out


def series(
    indices: Sequence[int], per_iteration: Sequence[Mapping[str, float] | None]
) -> dict[str, np.ndarray]:
    """The scores as arrays over the iterations that have them (for plotting).

    Args:
        indices: the iteration numbers.
        per_iteration: each iteration's :data:`METRICS` or ``None``.

    Returns:
        ``iteration`` (``K`` ints) and one ``K``-array per name of :data:`METRICS`.
    """
    rows = [(i, s) for i, s in zip(indices, per_iteration, strict=True) if s]
    out = {"iteration": np.array([i for i, _ in rows], dtype=int)}
    for name in METRICS:
        out[name] = np.array([s.get(name, np.nan) for _, s in rows], dtype=float)
    return out


def figure(
    indices: Sequence[int], per_iteration: Sequence[Mapping[str, float] | None], title: str = ""
):
    """``model.png``: :func:`pmoloc.analysis.plots.model_figure` of the scores (coverage per output
    and
    pooled, RMSE with the predicted sd, NLPD per output and mean); ``None`` if no iteration
    has scores. (matplotlib is imported here, not with the module: importing it takes a second.)"""
    from pmoloc.analysis.plots import model_figure

    s = series(indices, per_iteration)
    if s["iteration"].size == 0:
        return None
    angle, pressure = "angle (°)", "pressure (kPa)"
    return model_figure(
        s["iteration"],
        nlpd={
            "angle": s["model_nlpd_angle"],
            "pressure": s["model_nlpd_pressure"],
            "mean": s["model_nlpd"],
        },
        rmse={angle: s["model_rmse_deg"], pressure: s["model_rmse_kpa"]},
        coverage={
            "angle": s["model_coverage95_angle"],
            "pressure": s["model_coverage95_pressure"],
            "both": s["model_coverage95"],
        },
        predicted_sd={angle: s["model_pred_sd_deg"], pressure: s["model_pred_sd_kpa"]},
        title=title,
    )
