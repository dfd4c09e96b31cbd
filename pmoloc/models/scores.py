"""One-step scores of a dynamics model: how good are its Gaussian predictions of transitions?
Pure functions of numpy arrays, like :mod:`pmoloc.metrics`.

The closed loop (:mod:`pmoloc.loop`) scores, per iteration, the model that acted on the
iteration's own ``T`` transitions -- held-out data: they were not in its training set
(:func:`score_iteration`). By default (no online updates) the model does not change within an
iteration, so one batched prediction at the iteration's end, before the next ``learn``, scores
the model learned on all data before the iteration (with ``background_learning`` the first
steps may still have been taken by the previous model; the scores are of the one learned for
this iteration). With online updates (a controller with ``observe`` and
``config.online_updates``) each transition is predicted as it arrives, by the model as it then
was, before ``observe`` adds it (:func:`predict_last`; the prequential score).

The predictive distribution is the model's Gaussian ``N(μ, σ²)`` of the *measured* next state
(noise included, as :meth:`pmoloc.models.gp.GPDynamicsModel.predict` returns it). Per output
``e`` (angle, pressure):

* NLPD -- negative log predictive density, natural log, averaged over the transitions:
  ``mean_t [½ log(2π σ²) + ½ (y − μ)² / σ²]``, in *normalised* units (each output divided by
  its range, the GP's own units: ``x_max − x_min`` for the angle, ``u_max − u_min`` for the
  pressure), so angle and pressure are comparable and the value means the same on every
  actuator. Lower is better; the physical-unit NLPD is this plus ``log(range)``;
* RMSE of the predictive mean, physical units (deg, kPa);
* coverage95 -- the fraction of transitions inside the central 95 % predictive interval
  ``μ ± 1.96 σ``: 0.95 for a calibrated model, below it for an over-confident one (σ too
  small), above it for an under-confident one;
* pred_sd -- the RMS predictive standard deviation ``sqrt(mean σ²)``, physical units: for a
  calibrated model it is close to the RMSE.

The logged metrics (:data:`METRICS`, MLflow ``step = i``): ``model_nlpd`` (the mean of the
two outputs' NLPDs), ``model_coverage95`` (pooled over both outputs: the fraction of all
``2T`` predicted values inside their interval), ``model_rmse_deg`` (angle), and per output
``model_nlpd_angle``, ``model_nlpd_pressure``, ``model_coverage95_angle``,
``model_coverage95_pressure``, ``model_rmse_kpa``, ``model_pred_sd_deg``,
``model_pred_sd_kpa``. A controller without a probabilistic model (ILMPC) has none of them:
they are absent from MLflow and ``null`` in ``summary.json``, never NaN.

The run means and ``model.png`` are in :mod:`pmoloc.analysis.diagnostics`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from pmoloc.errors import ModelError
from pmoloc.types import (
    ANGLE,
    PRESSURE,
    LaggedModel,
    ModelBased,
    NormalisedModel,
    ProbabilisticModel,
)

#: the two-sided 95 % standard-normal quantile, Φ⁻¹(0.975)
Z95 = 1.959963984540054

#: the per-iteration metric names, in logging order
METRICS = (
    "model_nlpd",
    "model_nlpd_angle",
    "model_nlpd_pressure",
    "model_rmse_deg",
    "model_rmse_kpa",
    "model_coverage95",
    "model_coverage95_angle",
    "model_coverage95_pressure",
    "model_pred_sd_deg",
    "model_pred_sd_kpa",
)


def one_step_scores(
    y_true: np.ndarray,
    mean: np.ndarray,
    var: np.ndarray,
    scale: np.ndarray | Sequence[float] | None = None,
) -> dict[str, np.ndarray | int]:
    """Scores of Gaussian one-step predictions, per output.

    Rows with a non-finite value in any of the three arrays are left out.

    Args:
        y_true: ``T x E`` observed values (physical units).
        mean: ``T x E`` predictive means.
        var: ``T x E`` predictive variances (noise included), > 0.
        scale: ``(E,)`` the units of the NLPD: each output is divided by its scale first
            (default 1: physical units). RMSE and ``pred_sd`` are always physical.

    Returns:
        ``nlpd``, ``rmse``, ``coverage95``, ``pred_sd``: ``(E,)`` arrays; ``n``: the number of
        rows scored. With no row left, every array is NaN and ``n`` is 0.

    Raises:
        ValueError: shapes differ or are not 2-D, or a finite variance is not > 0.
    """
    y, mu, v = (np.asarray(a, dtype=float) for a in (y_true, mean, var))
    if y.ndim != 2 or y.shape != mu.shape or y.shape != v.shape:
        raise ValueError(
            f"y_true, mean, var must all be T x E, got {y.shape}, {mu.shape}, {v.shape}"
        )
    E = y.shape[1]
    s = np.ones(E) if scale is None else np.asarray(scale, dtype=float).reshape(-1)
    if s.shape != (E,) or not np.all(s > 0):
        raise ValueError(f"scale must be {E} positive values, got {s}")
    keep = np.isfinite(y).all(1) & np.isfinite(mu).all(1) & np.isfinite(v).all(1)
    y, mu, v = y[keep], mu[keep], v[keep]
    if np.any(v <= 0):
        raise ValueError(f"predictive variances must be > 0, found min {v.min():g}")
    if len(y) == 0:
        nan = np.full(E, np.nan)
        return {
            "nlpd": nan,
            "rmse": nan.copy(),
            "coverage95": nan.copy(),
            "pred_sd": nan.copy(),
            "n": 0,
        }
    r2 = (y - mu) ** 2
    nlpd = 0.5 * np.log(2.0 * np.pi * v / s**2) + 0.5 * r2 / v
    return {
        "nlpd": nlpd.mean(0),
        "rmse": np.sqrt(r2.mean(0)),
        "coverage95": (r2 <= Z95**2 * v).mean(0),
        "pred_sd": np.sqrt(v.mean(0)),
        "n": int(len(y)),
    }


def model_metrics(scores: Mapping[str, Any]) -> dict[str, float]:
    """The logged metrics (:data:`METRICS`) of :func:`one_step_scores` on the actuator state
    ``[angle, pressure]``: headline values and per output."""
    nlpd, rmse, cov, sd = (
        np.asarray(scores[k], float) for k in ("nlpd", "rmse", "coverage95", "pred_sd")
    )
    out = {
        "model_nlpd": float(np.mean(nlpd[[ANGLE, PRESSURE]])),
        "model_nlpd_angle": float(nlpd[ANGLE]),
        "model_nlpd_pressure": float(nlpd[PRESSURE]),
        "model_rmse_deg": float(rmse[ANGLE]),
        "model_rmse_kpa": float(rmse[PRESSURE]),
        "model_coverage95": float(np.mean(cov[[ANGLE, PRESSURE]])),  # equal counts: pooled
        "model_coverage95_angle": float(cov[ANGLE]),
        "model_coverage95_pressure": float(cov[PRESSURE]),
        "model_pred_sd_deg": float(sd[ANGLE]),
        "model_pred_sd_kpa": float(sd[PRESSURE]),
    }
    return out


def predictor_of(controller: object) -> ProbabilisticModel | None:
    """The controller's probabilistic model, or ``None``: its ``model``
    (:class:`~pmoloc.types.ModelBased`) if that is a :class:`~pmoloc.types.ProbabilisticModel`
    (PMOLOC's and PILCO's GP). ILMPC's ARX model is not."""
    model = controller.model if isinstance(controller, ModelBased) else None
    return model if isinstance(model, ProbabilisticModel) else None


def history_of(model: object) -> int:
    """The number of past steps in the model's input (:class:`~pmoloc.types.LaggedModel`,
    ``GPConfig.history``; 0 without)."""
    return int(model.history or 0) if isinstance(model, LaggedModel) else 0


def predict_transitions(
    model: ProbabilisticModel,
    X: np.ndarray,
    U: np.ndarray,
    Y: np.ndarray | None = None,
    start: int = 0,
) -> tuple[np.ndarray, np.ndarray] | None:
    """One batched prediction of the next states of ``T`` transitions.

    Args:
        model: a model as returned by :func:`predictor_of`.
        X: ``N x nx`` states, U: ``N x nu`` controls, in order; rows ``start:`` are predicted.
        Y: ``N x nx`` next states: needed by a model with history (``model.history > 0``,
            a NARX GP), whose inputs include the past states and commands of each row,
            built from the rows before it (``model.augment``, trajectory breaks detected by
            ``X[t] != Y[t-1]``): pass the rows before ``start`` that the lags reach (all
            data, or at least the ``history`` rows before ``start``).
        start: the first row to predict (the rows before it only provide lags).

    Returns:
        ``T x nx`` predictive means and variances (``T = N - start``), or ``None`` if the
        model is not fitted (:class:`~pmoloc.errors.ModelError`) or ``T`` is 0.
    """
    if len(X) - start <= 0:
        return None
    X, U = np.asarray(X, float), np.asarray(U, float).reshape(len(X), -1)
    try:
        if history_of(model):
            if Y is None:
                raise ValueError("a model with history needs the next states Y for its lags")
            S = model.augment(X, U, np.asarray(Y, float))
            mean, var = model.predict(S[start:], U[start:])
        else:
            mean, var = model.predict(X[start:], U[start:])
    except ModelError:
        return None
    return np.asarray(mean, float), np.asarray(var, float)


def normalisation_of(model: object, nx: int) -> np.ndarray | None:
    """The ranges the NLPD is expressed in: the model's ``x_scale`` (``(nx,)``, the GP's
    normalisation, :class:`~pmoloc.types.NormalisedModel`) if it has one, else ``None``
    (physical units)."""
    scale = model.x_scale if isinstance(model, NormalisedModel) else None
    if scale is None:
        return None
    scale = np.asarray(scale, float).reshape(-1)
    return scale if scale.shape == (nx,) else None


def score_transitions(
    model: ProbabilisticModel, X: np.ndarray, U: np.ndarray, Y: np.ndarray, start: int = 0
) -> dict[str, float] | None:
    """:data:`METRICS` of ``model``'s one-step predictions of transitions ``X --U--> Y``
    (``N x nx``, ``N x nu``, ``N x nx``), rows ``start:`` (the rows before only provide the
    lags of a model with history, see :func:`predict_transitions`); ``None`` if it cannot
    predict them."""
    pred = predict_transitions(model, X, U, Y, start)
    if pred is None:
        return None
    Y = np.asarray(Y, float)[start:]
    return metrics_of_predictions(Y, *pred, scale=normalisation_of(model, np.shape(Y)[1]))


def metrics_of_predictions(
    Y: np.ndarray, mean: np.ndarray, var: np.ndarray, scale: np.ndarray | None = None
) -> dict[str, float] | None:
    """:data:`METRICS` of predictions ``N(mean, var)`` of ``Y`` (all ``T x nx``); ``None``
    if no row is finite."""
    scores = one_step_scores(Y, mean, var, scale)
    return model_metrics(scores) if scores["n"] > 0 else None


def predict_last(
    model: ProbabilisticModel,
    x: np.ndarray,
    u: float,
    X: np.ndarray,
    U: np.ndarray,
    Y: np.ndarray,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The model's predicted next state ``(mean, var)`` (``(nx,)`` each) of the transition
    ``x --u-->``, the last row of all data so far ``X, U, Y`` (a model with history takes the
    transition's lags from the rows before it); ``None`` if the model is not fitted yet."""
    k = history_of(model)
    if k:
        X, U, Y = (a[max(len(X) - k - 1, 0) :] for a in (X, U, Y))  # its k rows before
        pred = predict_transitions(model, X, U, Y, start=len(X) - 1)
    else:
        pred = predict_transitions(model, x[None], [[u]])
    return None if pred is None else (pred[0][0], pred[1][0])


def score_iteration(
    model: ProbabilisticModel,
    X: np.ndarray,
    U: np.ndarray,
    Y: np.ndarray,
    n0: int,
    predictions: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict[str, float] | None:
    """:data:`METRICS` of the model's one-step predictions of rows ``n0:`` of all data
    ``X, U, Y`` (one iteration's transitions): of ``predictions`` (``T x nx`` means and
    variances made as the transitions arrived, the prequential score) if given, else of one
    batched prediction now; ``None`` if none can be scored."""
    k = history_of(model)
    if predictions is None and k:  # the lags of row n0 reach k rows back
        w = max(n0 - k, 0)
        X, U, Y = (a[w:] for a in (X, U, Y))
        return score_transitions(model, X, U, Y, start=n0 - w)
    X, U, Y = (a[n0:] for a in (X, U, Y))
    if predictions is None:
        return score_transitions(model, X, U, Y)
    scale = normalisation_of(model, Y.shape[1])
    return metrics_of_predictions(Y, *predictions, scale)
