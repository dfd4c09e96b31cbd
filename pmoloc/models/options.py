"""The options of the GP dynamics model, :class:`GPConfig` (the ``controller.model``
section of a config; docs/method.md), checked when constructed."""

from __future__ import annotations

from dataclasses import dataclass

from pmoloc.errors import ConfigError

MAX_HISTORY = 5
"""The largest ``GPConfig.history``: each past step adds ``nx + nu`` input dimensions."""


@dataclass(frozen=True)
class GPConfig:
    """Options of :class:`~pmoloc.models.gp.GPDynamicsModel` (all in normalised units).

    Attributes:
        noise_floor: lower bound of each output's noise variance.
        jitter: diagonal jitter added to every Gram matrix; raised tenfold (up to
            ``max_jitter``) when a factorisation fails.
        max_jitter: the largest jitter tried before giving up.
        first_iters: L-BFGS iterations of the first fit (cold start).
        refit_iters: L-BFGS iterations of later fits (warm-started from the last values).
        lengthscale_curb: lengthscales are kept within this factor of the input spread.
        snr_curb: signal-to-noise ratios (``sf / sn``) are kept below this value.
        curb_power: steepness of the curb penalty (PILCO's ``hypCurb`` uses 30).
        curb_weight: ``"per_point"``: the curb is added to the negative log marginal
            likelihood per point, ``NLL / N`` (PMOLOC's default); ``"total"``: to the full
            ``NLL``, as pilco-matlab's ``hypCurb.m`` does (N times lighter).
        trainer: ``"analytic"`` (closed-form gradients) or ``"gpytorch"`` (autograd
            through GPyTorch's ``ExactMarginalLogLikelihood``).
        max_points: data budget: with more transitions, the GP is fitted on the newest half
            of the budget plus a space-filling (greedy farthest-point) subset of the older
            ones, so the cost of a fit stops growing (``None``: all data).
        hyper_points: the hyperparameters are learned on at most this many of the (budgeted)
            points, a uniformly random subset that is stable as data arrive (see
            :func:`~pmoloc.models.budget.stable_sample`); the posterior is then factorised on
            all of them (``None``: learn on all). The objective and its gradient cost
            ``O(N³)`` per evaluation, and a few hundred points pin down the 5
            hyperparameters of each output.
        history: ``k``, the number of past steps in the input (a NARX model, for the
            actuators' hysteresis; ``0``: the input is ``[x_t, u_t]``, as in the paper). With
            ``k > 0`` the input is ``[x_t, x_{t-1}, u_{t-1}, …, x_{t-k}, u_{t-k}, u_t]``
            (:func:`~pmoloc.models.narx.lag_features`; past states normalised like ``x``,
            past commands like ``u``), the target is still the one-step change of ``x``, and
            the control stays the last column, so the decision cache's factorisation stays
            exact (the lags belong to its "state" factor). An integer in ``[0, MAX_HISTORY]``.
    """

    noise_floor: float = 1e-6
    jitter: float = 1e-9
    max_jitter: float = 1e-2
    first_iters: int = 60
    refit_iters: int = 5
    lengthscale_curb: float = 100.0
    snr_curb: float = 1000.0
    curb_power: int = 30
    curb_weight: str = "per_point"
    trainer: str = "analytic"
    max_points: int | None = 1000
    hyper_points: int | None = 150
    history: int = 0

    def __post_init__(self) -> None:
        h = self.history
        if isinstance(h, bool) or not isinstance(h, int | float) or h != int(h):
            raise ConfigError("controller.model.history", f"expected an integer, got {h!r}")
        if not 0 <= h <= MAX_HISTORY:
            raise ConfigError(
                "controller.model.history", f"expected 0 <= history <= {MAX_HISTORY}, got {h:g}"
            )
        object.__setattr__(self, "history", int(h))

        if not self.noise_floor > 0:
            raise ConfigError("model.noise_floor", f"must be > 0, got {self.noise_floor}")
        if not 0 < self.jitter <= self.max_jitter:
            raise ConfigError(
                "model.jitter",
                f"need 0 < jitter <= max_jitter, got {self.jitter}, {self.max_jitter}",
            )
        if self.first_iters < 1:
            raise ConfigError("model.first_iters", f"must be >= 1, got {self.first_iters}")
        if self.refit_iters < 0:
            raise ConfigError("model.refit_iters", f"must be >= 0, got {self.refit_iters}")
        if self.max_points is not None and self.max_points < 10:
            raise ConfigError("model.max_points", f"must be null or >= 10, got {self.max_points}")
        if self.hyper_points is not None and self.hyper_points < 10:
            raise ConfigError(
                "model.hyper_points", f"must be null or >= 10, got {self.hyper_points}"
            )
        if self.curb_weight not in ("per_point", "total"):
            raise ConfigError(
                "model.curb_weight",
                f"expected 'per_point' or 'total', got {self.curb_weight!r}",
            )
        if self.trainer not in ("analytic", "gpytorch"):
            raise ConfigError(
                "model.trainer", f"expected 'analytic' or 'gpytorch', got {self.trainer!r}"
            )
