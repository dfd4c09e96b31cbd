"""Gaussian-process dynamics model (paper Section II, docs/method.md).

One GP per state dimension, batched over the ``E = nx`` outputs, on the normalised input
``z = [x, u]`` (``N x D``, ``D = nx + nu``) with the normalised one-step change ``Δx`` as
target (``N x E``). Kernel: squared exponential with ARD lengthscales and an output scale;
Gaussian likelihood with a noise floor; float64 throughout.

The model is defined as a GPyTorch ``ExactGP`` (:class:`BatchedExactGP`, the reference
implementation, also used by ``trainer="gpytorch"``). The default ``trainer="analytic"``
maximises *the same* objective -- the exact log marginal likelihood plus a PILCO-style
hyperparameter curb -- with closed-form gradients, which avoids back-propagating through the
Cholesky factorisation (about 5x faster here; ``tests/test_gp.py`` checks both agree).

Normalisation: each input and target is divided by its physical range (docs/method.md), so
lengthscales, the noise floor, ``sigma_c`` and ``lambda`` mean the same on every actuator.

After every fit the posterior is factorised once (Cholesky factor ``L`` and ``β = L⁻¹ y``)
and cached, so a prediction for ``M`` candidates costs kernel evaluations and one triangular
solve -- no GPyTorch call on the decision path. A decision (one state, ``M`` candidates, any
set: the grid or drawn anew) goes through :mod:`pmoloc.models.decision`, which expands the
kernel's control factor once per fit and costs one solve with ``r`` ~ 10-30 right-hand sides
whatever ``M`` is. Cost control for long runs:

* ``max_points``: a data budget (newest half + a streaming farthest-point subset of older
  data) bounds the posterior;
* ``hyper_points``: hyperparameters are learned on a stable random subset of the budget;
* :meth:`GPDynamicsModel.append`: rank-one updates add samples between fits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gpytorch
import numpy as np
import torch
from scipy.linalg.lapack import dpotri

from pmoloc.errors import ModelError
from pmoloc.models.decision import DecisionCache, block_terms, trsm

_DT = torch.float64
MAX_HISTORY = 5
"""The largest ``GPConfig.history``: each past step adds ``nx + nu`` input dimensions."""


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


@dataclass(frozen=True)
class GPConfig:
    """Options of :class:`GPDynamicsModel` (all in normalised units).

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
            :func:`stable_sample`); the posterior is then factorised on all of them (``None``:
            learn on all). The objective and its gradient cost ``O(N³)`` per evaluation, and a
            few hundred points pin down the 5 hyperparameters of each output.
        history: ``k``, the number of past steps in the input (a NARX model, for the
            actuators' hysteresis; ``0``: the input is ``[x_t, u_t]``, as in the paper). With
            ``k > 0`` the input is ``[x_t, x_{t-1}, u_{t-1}, …, x_{t-k}, u_{t-k}, u_t]``
            (:func:`lag_features`; past states normalised like ``x``, past commands like
            ``u``), the target is still the one-step change of ``x``, and the control stays
            the last column, so the decision cache's factorisation stays exact (the lags
            belong to its "state" factor). An integer in ``[0, MAX_HISTORY]``.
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
        from pmoloc.errors import ConfigError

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


class BatchedExactGP(gpytorch.models.ExactGP):
    """``E`` independent SE-ARD GPs as one batched GPyTorch model.

    Args:
        train_z: ``E x N x D`` inputs (the same inputs expanded over the batch).
        train_y: ``E x N`` targets.
        likelihood: a batched ``GaussianLikelihood``.
    """

    def __init__(self, train_z: torch.Tensor, train_y: torch.Tensor, likelihood) -> None:
        super().__init__(train_z, train_y, likelihood)
        batch = torch.Size([train_y.shape[0]])
        dims = train_z.shape[-1]
        self.mean_module = gpytorch.means.ZeroMean(batch_shape=batch)
        self.covar_module = gpytorch.kernels.ScaleKernel(
            gpytorch.kernels.RBFKernel(ard_num_dims=dims, batch_shape=batch), batch_shape=batch
        )

    def forward(self, z: torch.Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(z), self.covar_module(z))


@dataclass
class Hypers:
    """Log-hyperparameters of the ``E`` GPs: ``log_ls`` (``E x D``), ``log_sf2`` and
    ``log_sn2`` (``E``; the noise variance is ``noise_floor + exp(log_sn2)``)."""

    log_ls: torch.Tensor
    log_sf2: torch.Tensor
    log_sn2: torch.Tensor

    def flat(self) -> torch.Tensor:
        return torch.cat([self.log_ls.reshape(-1), self.log_sf2, self.log_sn2])

    @staticmethod
    def unflat(theta: torch.Tensor, E: int, D: int) -> Hypers:
        return Hypers(theta[: E * D].reshape(E, D), theta[E * D : E * D + E], theta[E * D + E :])


def _cholesky(K: torch.Tensor, jitter: float, max_jitter: float) -> tuple[torch.Tensor, float]:
    """Cholesky factor of a batch of SPD matrices; on failure, add ``jitter`` to the diagonal
    and raise it tenfold until it succeeds (so a well-posed ``K`` is factorised exactly)."""
    L, info = torch.linalg.cholesky_ex(K)
    if not bool(info.any()):
        return L, 0.0
    eye = torch.eye(K.shape[-1], dtype=_DT)
    j = jitter
    while True:
        L, info = torch.linalg.cholesky_ex(K + j * eye)
        if not bool(info.any()):
            return L, j
        j *= 10.0
        if j > max_jitter:
            raise ModelError(
                f"Gram matrix not positive definite even with jitter {max_jitter:g} "
                f"(N = {K.shape[-1]}); the data contain non-finite values or the "
                "hyperparameters collapsed"
            )


def _exp_neg_half_(d: torch.Tensor) -> torch.Tensor:
    """``d ← exp(−d / 2)`` in place, through numpy (its vectorised float64 ``exp`` is 2.8x
    torch's here; elementwise, so no BLAS thread pool is involved)."""
    a = d.numpy()
    np.multiply(a, -0.5, out=a)
    np.exp(a, out=a)
    return d


def _cholesky_inverse(L: torch.Tensor) -> torch.Tensor:
    """``(L Lᵀ)⁻¹`` for a batch of lower Cholesky factors (``E x N x N``), by LAPACK's
    ``potri``: same arithmetic, and 2-5x faster than ``torch.cholesky_inverse`` on CPUs where
    torch's MKL serves this call slowly."""
    out = torch.empty_like(L)
    for e in range(L.shape[0]):
        # L in C order is Lᵀ (the upper factor) in Fortran order: LAPACK reads it without a copy
        inv, info = dpotri(L[e].numpy().T, lower=0)
        if info != 0:
            raise ModelError(f"inverting the Gram matrix failed (LAPACK potri info {info})")
        low = torch.from_numpy(inv.T)  # the lower triangle holds the inverse
        out[e] = low.tril() + low.tril(-1).mT
    return out


def stable_sample(rows: np.ndarray, k: int) -> np.ndarray:
    """Positions (sorted) of ``k`` of the data rows numbered ``rows``: those with the smallest
    pseudo-random priority, a fixed hash of the row number (a bottom-k sample). The choice
    is uniformly random, independent of the values (so perturbing the data cannot change it)
    and stable as data arrive: a row, once chosen, stays until rows of lower priority outnumber
    it, so consecutive warm-started refits see nearly the same points."""
    z = np.asarray(rows, dtype=np.uint64) + np.uint64(0x9E3779B97F4A7C15)  # splitmix64
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z ^= z >> np.uint64(31)
    return np.sort(np.argsort(z, kind="stable")[:k])


def budget_subset(Z: np.ndarray, budget: int, pool: np.ndarray | None = None) -> np.ndarray:
    """Indices (sorted) of ``budget`` rows of ``Z`` (``N x D``, oldest first): the newest
    ``budget // 2`` -- the model must follow the actuator as it changes -- plus a greedy
    farthest-point selection of the older rows, which covers the visited input space with
    as few points as possible (near-duplicates from holding a set-point go first).

    Args:
        pool: the older rows that may be picked (default all of them).
    """
    n_recent = budget // 2
    recent = np.arange(len(Z) - n_recent, len(Z))
    pool = np.arange(len(Z) - n_recent) if pool is None else np.asarray(pool)
    if len(pool) <= budget - n_recent:
        return np.sort(np.concatenate([pool, recent]))
    old = Z[pool]
    d = np.full(len(old), np.inf)
    sq_old = (old * old).sum(1)
    for chunk in np.array_split(Z[recent], max(1, n_recent // 256)):  # distance to the recent
        d2 = sq_old[:, None] + (chunk * chunk).sum(1)[None, :] - 2.0 * old @ chunk.T
        np.minimum(d, d2.min(1).clip(0.0), out=d)
    picks = np.empty(budget - n_recent, dtype=int)
    # a small pool (the streaming case): all pairwise distances at once, then each pick is
    # one row lookup (5x faster than recomputing a row per pick)
    pair = None
    if len(old) <= 2048:
        pair = (sq_old[:, None] + sq_old[None, :] - 2.0 * old @ old.T).clip(0.0)
    for k in range(len(picks)):
        j = int(d.argmax())
        picks[k] = j
        np.minimum(d, pair[j] if pair is not None else ((old - old[j]) ** 2).sum(1), out=d)
        d[j] = -1.0
    return np.sort(np.concatenate([pool[picks], recent]))


class GPDynamicsModel:
    """Batched GP model of ``Δx`` given ``[x, u]`` in normalised units.

    Args:
        x_low, x_high: physical ranges of the state dimensions (``nx``), used to normalise
            state inputs and targets.
        u_low, u_high: physical range of the control (``nu``).
        config: options, see :class:`GPConfig`.
    """

    def __init__(
        self,
        x_low: np.ndarray,
        x_high: np.ndarray,
        u_low: np.ndarray,
        u_high: np.ndarray,
        config: GPConfig | None = None,
    ) -> None:
        self.config = config or GPConfig()
        self.x_low = np.asarray(x_low, float)
        self.x_scale = np.asarray(x_high, float) - self.x_low
        self.u_low = np.asarray(u_low, float)
        self.u_scale = np.asarray(u_high, float) - self.u_low
        if np.any(self.x_scale <= 0) or np.any(self.u_scale <= 0):
            raise ModelError("state and control ranges must have high > low")
        self.nx, self.nu = self.x_scale.size, self.u_scale.size
        self.history = k = self.config.history
        # the "state" part of the input (the current state and, with history, the lags),
        # normalised like x (states) and u (commands); the control u_t is the last column
        self.ns = self.nx + k * (self.nx + self.nu)
        self.s_low = self.x_low
        self.s_scale = self.x_scale
        if k:
            self.s_low = np.concatenate([self.x_low] + [self.x_low, self.u_low] * k)
            self.s_scale = np.concatenate([self.x_scale] + [self.x_scale, self.u_scale] * k)
        self.E, self.D = self.nx, self.ns + self.nu
        self.hypers: Hypers | None = None
        self._decision_cache = None
        self._archive = None  # the data budget's older rows kept by the last fit
        self._K_inv = None
        self.num_points = 0
        self.last_nll = float("nan")

    @classmethod
    def for_actuator(
        cls, u_min: float, u_max: float, x_min: float, x_max: float, config: GPConfig | None = None
    ) -> GPDynamicsModel:
        """The model of an actuator's state ``[angle, pressure]`` and command ``u``: the angle
        is normalised by ``[x_min, x_max]``, the pressure and the command by ``[u_min, u_max]``."""
        return cls([x_min, u_min], [x_max, u_max], [u_min], [u_max], config)

    def spawn(self) -> GPDynamicsModel:
        """An unfitted copy with the same ranges and options, warm-started from this model's
        hyperparameters (for fitting in the background while this one keeps predicting)."""
        new = GPDynamicsModel(
            self.x_low, self.x_low + self.x_scale, self.u_low, self.u_low + self.u_scale,
            self.config,
        )  # fmt: skip
        new.hypers = self.hypers
        new._archive = self._archive
        return new

    # ----------------------------------------------------------------- normalisation
    def normalise_inputs(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``N x ns`` states (with history: the NARX states of :meth:`augment`) and
        ``N x nu`` controls -> ``N x D`` normalised inputs."""
        return np.hstack([(X - self.s_low) / self.s_scale, (U - self.u_low) / self.u_scale])

    def augment(self, X: np.ndarray, U: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """The model's "state" input of transitions in order (``N x ns``): ``X`` itself
        without history, else :func:`lag_features`."""
        return lag_features(X, U, Y, self.history)

    # ----------------------------------------------------------------- learning
    def fit(self, X: np.ndarray, U: np.ndarray, Y: np.ndarray) -> None:
        """Re-learn all hyperparameters on the data and factorise the posterior.

        Args:
            X: ``N x nx`` states, U: ``N x nu`` controls, Y: ``N x nx`` next states.
        """
        X, U, Y = (np.asarray(a, float) for a in (X, U, Y))
        shapes = f"X {X.shape}, U {U.shape}, Y {Y.shape}"
        if X.ndim != 2 or U.ndim != 2 or Y.ndim != 2:
            raise ModelError(
                f"expected 2-D arrays N x {self.nx}, N x {self.nu}, N x {self.nx}; got {shapes}"
            )
        if X.shape[1] != self.nx or Y.shape[1] != self.nx or U.shape[1] != self.nu:
            raise ModelError(
                f"expected {self.nx} state and {self.nu} control columns; got {shapes}"
            )
        if not (len(X) == len(U) == len(Y)) or len(X) < 2:
            raise ModelError(f"need >= 2 aligned samples; got {shapes}")
        if not (np.isfinite(X).all() and np.isfinite(U).all() and np.isfinite(Y).all()):
            raise ModelError("training data contain NaN or inf")
        Zn = self.normalise_inputs(self.augment(X, U, Y), U)
        keep = self._budget_indices(Zn)
        if keep is not None:
            Zn, X, Y = Zn[keep], X[keep], Y[keep]
        Z = torch.as_tensor(Zn, dtype=_DT)
        T = torch.as_tensor((Y - X) / self.x_scale, dtype=_DT).T.contiguous()  # E x N
        # Hyperparameters are learned on at most ``hyper_points`` of them (a stable random
        # sample by row number), the posterior is then factorised on all.
        hp = self.config.hyper_points
        sub = None
        if hp is not None and len(Zn) > hp:
            sub = stable_sample(np.arange(len(X)) if keep is None else keep, hp)
        self._Z, self._T = (Z, T) if sub is None else (Z[sub], T[:, sub].contiguous())
        Zh = self._Z
        self._sqdiff = ((Zh.T.unsqueeze(-1) - Zh.T.unsqueeze(-2)) ** 2).reshape(self.D, -1)
        self._log_spread = torch.log(Zh.std(0).clamp_min(1e-3))  # D

        best, best_val = None, math.inf
        if self.hypers is not None:  # warm start from the last fit
            best, best_val = self._optimise(self.hypers, self.config.refit_iters)
        if not math.isfinite(best_val):  # cold start (first fit, or the warm start failed)
            best, best_val = self._optimise(self._default_hypers(self._T), self.config.first_iters)
        if not math.isfinite(best_val):
            raise ModelError("marginal likelihood is not finite at any start; check the data")
        self.hypers, self.last_nll = best, best_val
        self.num_points = len(Z)
        self._factorise(Z, T, reuse=sub is None)

    def _budget_indices(self, Z: np.ndarray) -> np.ndarray | None:
        """Rows of ``Z`` (all data, oldest first) kept under ``max_points`` (``None``: all).

        Streaming: when ``Z`` extends the data of the previous fit (the loop's case), only the
        older rows kept last time plus the rows that have aged out of the newest half since
        compete for the older half of the budget, so selection costs ``O(budget²)`` however
        long the run; on other data it selects from scratch.
        """
        budget = self.config.max_points
        if budget is None or len(Z) <= budget:
            self._archive = None
            return None
        start = len(Z) - budget // 2  # rows before ``start`` are "older"
        pool, prev = None, getattr(self, "_archive", None)
        if prev is not None:
            prev_start, idx, rows = prev
            if prev_start <= start and np.array_equal(Z[idx], rows):
                pool = np.concatenate([idx, np.arange(prev_start, start)])
        keep = budget_subset(Z, budget, pool)
        old = keep[keep < start]
        self._archive = (start, old, Z[old])
        return keep

    def _default_hypers(self, T: torch.Tensor) -> Hypers:
        var = T.var(1).clamp_min(10 * self.config.noise_floor)
        return Hypers(
            log_ls=self._log_spread.expand(self.E, self.D).clone(),
            log_sf2=torch.log(var),
            log_sn2=torch.log(var / 100.0),
        )

    def _optimise(self, h0: Hypers, iters: int) -> tuple[Hypers, float]:
        """Minimise the penalised negative log marginal likelihood from ``h0``.

        SciPy's L-BFGS-B (unbounded) with at most ``iters`` iterations and ``1.25 * iters``
        objective evaluations, stopping at a largest gradient component below 1e-6. (Not
        ``torch.optim.LBFGS``: every torch optimiser imports ``torch._dynamo`` on first use,
        ~1.1 s of a 4 s smoke run.) The best point evaluated is returned, also when the
        search stops on an error (:class:`ModelError`, a failed factorisation).
        """
        from scipy.optimize import minimize

        objective = (
            self._objective_analytic
            if self.config.trainer == "analytic"
            else (self._objective_gpytorch)
        )
        theta0 = h0.flat().detach().clone()
        best = [math.inf, theta0]

        def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
            theta = torch.from_numpy(np.array(x, dtype=np.float64))
            val, grad = objective(theta)
            if not math.isfinite(val):  # steer the line search away from a bad region
                return 1e10, np.zeros_like(x)
            if val < best[0]:
                best[0], best[1] = val, theta.clone()
            return val, grad.detach().numpy().astype(np.float64, copy=True)

        if iters > 0:
            try:
                minimize(
                    fun, theta0.numpy(), jac=True, method="L-BFGS-B",
                    options={"maxiter": iters, "maxfun": max(iters * 5 // 4, 1),
                             "gtol": 1e-6, "ftol": 1e-12, "maxcor": 20},
                )  # fmt: skip
            except ModelError:
                pass  # keep the best point the line search visited
        if not math.isfinite(best[0]):
            val, _ = objective(theta0)
            best = [val, theta0]
        return Hypers.unflat(best[1], self.E, self.D), best[0]

    def _penalty(self, h: Hypers) -> tuple[torch.Tensor, Hypers]:
        """PILCO's ``hypCurb``: a steep wall keeping lengthscales within ``lengthscale_curb``
        of the input spread and the signal-to-noise ratio below ``snr_curb``, weighted for
        the per-point objective ``NLL / N`` (``curb_weight``)."""
        c, p = self.config, self.config.curb_power
        a = (h.log_ls - self._log_spread) / math.log(c.lengthscale_curb)
        sn2 = c.noise_floor + torch.exp(h.log_sn2)
        b = 0.5 * (h.log_sf2 - torch.log(sn2)) / math.log(c.snr_curb)
        w = 1.0 / self._T.shape[1] if c.curb_weight == "total" else 1.0  # of NLL / N
        val = w * ((a**p).sum() + (b**p).sum())
        g_ls = w * p * a ** (p - 1) / math.log(c.lengthscale_curb)
        g_b = w * p * b ** (p - 1) * 0.5 / math.log(c.snr_curb)
        g_sn = -g_b * torch.exp(h.log_sn2) / sn2
        return val, Hypers(g_ls, g_b, g_sn)

    def _gram(self, h: Hypers) -> tuple[torch.Tensor, torch.Tensor]:
        """Noise-free Gram matrices ``Kf`` and ``K = Kf + diag(sn2)`` (``E x N x N``)."""
        N = self._T.shape[1]
        inv_ls2 = torch.exp(-2.0 * h.log_ls)  # E x D
        Kf = _exp_neg_half_(inv_ls2 @ self._sqdiff).reshape(self.E, N, N)
        Kf.mul_(torch.exp(h.log_sf2)[:, None, None])
        K = Kf.clone()
        K.diagonal(dim1=-2, dim2=-1).add_((self.config.noise_floor + torch.exp(h.log_sn2))[:, None])
        return Kf, K

    def _objective_analytic(self, theta: torch.Tensor) -> tuple[float, torch.Tensor]:
        """Penalised NLL / N and its gradient with respect to ``theta``, in closed form.

        ``dNLL/dθ = ½ Σᵢⱼ Wᵢⱼ ∂Kᵢⱼ/∂θ`` with ``W = K⁻¹ − ααᵀ``; ``∂K/∂log ℓ_d = Kf ⊙ Δ²_d / ℓ_d²``,
        ``∂K/∂log sf² = Kf``, ``∂K/∂log sn² = exp(log sn²) I``. The factorisation of each
        evaluation is kept in ``self._last_factor`` so the final one need not be recomputed.
        """
        h = Hypers.unflat(theta, self.E, self.D)
        T, N = self._T, self._T.shape[1]
        Kf, K = self._gram(h)
        try:
            L, jitter = _cholesky(K, self.config.jitter, self.config.max_jitter)
        except ModelError:
            return math.inf, torch.zeros_like(theta)
        alpha = torch.cholesky_solve(T.unsqueeze(-1), L).squeeze(-1)  # E x N
        nll = 0.5 * (T * alpha).sum(-1) + torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
        nll = nll + 0.5 * N * math.log(2 * math.pi)
        Kinv = _cholesky_inverse(L)
        self._last_factor = (theta.clone(), L, alpha, Kinv, jitter)
        W = Kinv - alpha.unsqueeze(-1) * alpha.unsqueeze(-2)
        WK = (W * Kf).reshape(self.E, N * N)
        g_ls = 0.5 * (WK @ self._sqdiff.T) * torch.exp(-2.0 * h.log_ls)
        g_sf2 = 0.5 * WK.sum(-1)
        g_sn2 = 0.5 * torch.diagonal(W, dim1=-2, dim2=-1).sum(-1) * torch.exp(h.log_sn2)
        pen, gp = self._penalty(h)
        val = nll.sum() / N + pen
        grad = Hypers(g_ls / N + gp.log_ls, g_sf2 / N + gp.log_sf2, g_sn2 / N + gp.log_sn2)
        return float(val), grad.flat()

    def _objective_gpytorch(self, theta: torch.Tensor) -> tuple[float, torch.Tensor]:
        """The same objective through GPyTorch's exact marginal likelihood and autograd."""
        theta = theta.clone().requires_grad_(True)
        h = Hypers.unflat(theta, self.E, self.D)
        gp = self._gpytorch_model(h)
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(gp.likelihood, gp)
        gp.train()
        with (
            gpytorch.settings.max_cholesky_size(10**9),
            gpytorch.settings.cholesky_jitter(self.config.jitter),
        ):
            try:
                nll = -mll(gp(*gp.train_inputs), self._T).sum()  # mll is already / N
            except Exception:  # NotPSDError and friends
                return math.inf, torch.zeros_like(theta)
        pen, _ = self._penalty(h)
        val = nll + pen  # GPyTorch's -mll is already divided by N, 2π term included
        (grad,) = torch.autograd.grad(val, theta)
        return float(val.detach()), grad

    def _gpytorch_model(self, h: Hypers, Z=None, T=None) -> BatchedExactGP:
        """A GPyTorch model carrying hyperparameters ``h`` as differentiable tensors, on the
        hyperparameter-fitting data (default) or on inputs ``Z`` and targets ``T``."""
        lik = gpytorch.likelihoods.GaussianLikelihood(
            batch_shape=torch.Size([self.E]),
            noise_constraint=gpytorch.constraints.GreaterThan(0.0),
        )
        Z, T = (self._Z, self._T) if Z is None else (Z, T)
        Zb = Z.unsqueeze(0).expand(self.E, *Z.shape)
        gp = BatchedExactGP(Zb, T, lik).to(_DT)  # float64 whatever torch's default dtype
        # Replace the raw parameters by functions of theta so autograd reaches theta.
        # The constraints' transforms are softplus; set raw values through the inverse.
        ls = torch.exp(h.log_ls).reshape(self.E, 1, self.D)
        sf2 = torch.exp(h.log_sf2)
        sn2 = self.config.noise_floor + torch.exp(h.log_sn2)
        del gp.covar_module.base_kernel.raw_lengthscale
        del gp.covar_module.raw_outputscale
        del lik.noise_covar.raw_noise
        base = gp.covar_module.base_kernel
        base.raw_lengthscale = base.raw_lengthscale_constraint.inverse_transform(ls)
        gp.covar_module.raw_outputscale = (
            gp.covar_module.raw_outputscale_constraint.inverse_transform(sf2)
        )
        lik.noise_covar.raw_noise = lik.noise_covar.raw_noise_constraint.inverse_transform(
            sn2.reshape(self.E, 1)
        )
        return gp

    def to_gpytorch(self) -> BatchedExactGP:
        """The fitted model as a GPyTorch ``ExactGP`` in eval mode (for inspection)."""
        if self.hypers is None:
            raise ModelError("the model has not been fitted yet")
        with torch.no_grad():
            gp = self._gpytorch_model(self.hypers, self.train_inputs, self.train_targets)
        gp.eval()
        return gp

    # ----------------------------------------------------------------- posterior
    def _factorise(self, Z: torch.Tensor, T: torch.Tensor, reuse: bool) -> None:
        """Factorise the posterior on inputs ``Z`` and targets ``T`` and cache it: the Cholesky
        factor ``L`` of ``K + diag(sn²)`` and ``β = L⁻¹ y`` (``α`` and ``K⁻¹`` only on demand).

        Args:
            reuse: ``Z`` is the set the hyperparameters were fitted on, so the objective's
                last factorisation can be kept if it was at the optimum.
        """
        h = self.hypers
        cached = getattr(self, "_last_factor", None) if reuse else None
        if cached is not None and torch.equal(cached[0], h.flat()):
            _, L, _, Kinv, self.jitter_used = cached
        else:
            L, self.jitter_used = _cholesky(self._gram_of(h, Z), self.config.jitter,
                                            self.config.max_jitter)  # fmt: skip
            Kinv = None
        self._last_factor = None
        # Cached posterior, torch tensors: one threading runtime (torch's) on the whole hot
        # path -- mixing numpy's OpenBLAS pool with torch's OpenMP pool made both spin-wait
        # for the same two cores (2.4x slower here).
        self.lengthscales = torch.exp(h.log_ls)  # E x D
        self.signal_var = torch.exp(h.log_sf2)  # E
        self.noise_var = self.config.noise_floor + torch.exp(h.log_sn2)  # E
        self._Zp, self._Tp, self._L = Z, T, L  # N x D, E x N, E x N x N (lower)
        self._beta = torch.linalg.solve_triangular(L, T.unsqueeze(-1), upper=False)  # E x N x 1
        self._K_inv, self._alpha = Kinv, None
        self._block = None  # points appended since the fit, see append()
        self._decision_cache = None  # see decisions

    # The posterior as arrays (PILCO's moment matching, inspection). Points appended since
    # the last fit are first folded into the factor.
    @property
    def train_inputs(self) -> torch.Tensor:
        """``N x D`` normalised inputs of the posterior."""
        self._fold()
        return self._Zp

    @property
    def train_targets(self) -> torch.Tensor:
        """``E x N`` normalised targets of the posterior."""
        self._fold()
        return self._Tp

    @property
    def chol(self) -> torch.Tensor:
        """``E x N x N`` lower Cholesky factor of ``K + diag(sn²)``."""
        self._fold()
        return self._L

    @property
    def alpha(self) -> torch.Tensor:
        """``E x N`` weights ``α = (K + diag(sn²))⁻¹ y``."""
        self._fold()
        if self._alpha is None:
            self._alpha = torch.linalg.solve_triangular(self._L.mT, self._beta, upper=True)[..., 0]
        return self._alpha

    @property
    def K_inv(self) -> torch.Tensor:
        """``(K + diag(sn²))⁻¹``, ``E x N x N`` (computed from the factor on first use; the
        decision path needs only ``L``)."""
        if self.hypers is None:
            raise ModelError("the model has not been fitted yet")
        self._fold()
        if self._K_inv is None:
            self._K_inv = _cholesky_inverse(self._L)
        return self._K_inv

    # ----------------------------------------------------------------- online updates
    def append(self, x: np.ndarray, u: np.ndarray, y: np.ndarray) -> bool:
        """Add one transition to the posterior without re-learning (a rank-one update).

        ``x`` is the model's state input (``ns``: with history, the NARX state
        ``[x_t, x_{t-1}, u_{t-1}, …]``; its first ``nx`` entries are ``x_t``).

        The Cholesky factor of the fit stays untouched; the appended points form a block,
        ``chol(K_all) = [[L, 0], [Wᵀ, S]]`` with ``W = L⁻¹ K(Z, Z_new)`` (``N x k``) and the
        Schur factor ``S`` (``k x k``), extended by one row per point in ``O(N² + N k)``.
        Predictions then equal those of a factorisation on all points at the same
        hyperparameters (to rounding). The next :meth:`fit` starts afresh.

        Returns:
            ``False`` if the point was not added (non-finite, or numerically redundant).
        """
        if self.hypers is None:
            raise ModelError("the model has not been fitted yet")
        x, u, y = (np.asarray(a, float).reshape(-1) for a in (x, u, y))
        if x.size != self.ns:
            raise ModelError(self._state_size_message(x.size))
        if not (np.isfinite(x).all() and np.isfinite(u).all() and np.isfinite(y).all()):
            return False
        z = torch.as_tensor(self.normalise_inputs(x[None], u[None]), dtype=_DT)  # 1 x D
        t = torch.as_tensor((y - x[: self.nx]) / self.x_scale, dtype=_DT)  # E
        blk = self._block
        Zb = z if blk is None else torch.cat([blk["Z"], z])
        ls = self.lengthscales[:, None, :]
        d2 = (((Zb[None] - z[None]) / ls) ** 2).sum(-1)  # E x k+1, to the block incl. itself
        c = self.signal_var[:, None] * torch.exp(-0.5 * d2)
        b = self.signal_var[:, None] * torch.exp(
            -0.5 * (((self._Zp[None] - z[None]) / ls) ** 2).sum(-1)
        )
        w = torch.linalg.solve_triangular(self._L, b.unsqueeze(-1), upper=False)  # E x N x 1
        if blk is None:
            s = torch.zeros(self.E, 0, 1, dtype=_DT)
            beta2 = torch.zeros(self.E, 0, 1, dtype=_DT)
        else:
            rhs = c[:, :-1, None] - blk["W"].mT @ w
            s = torch.linalg.solve_triangular(blk["S"], rhs, upper=False)  # E x k x 1
            beta2 = blk["beta"]
        delta2 = c[:, -1] + self.noise_var - (w**2).sum((1, 2)) - (s**2).sum((1, 2))
        if not bool((delta2 > 1e-3 * self.noise_var).all()):
            return False  # rounding would dominate; the next fit takes it
        delta = delta2.sqrt()
        bnew = t - (w[..., 0] * self._beta[..., 0]).sum(1) - (s[..., 0] * beta2[..., 0]).sum(1)
        k = s.shape[1]
        S = torch.zeros(self.E, k + 1, k + 1, dtype=_DT)
        if blk is not None:
            S[:, :k, :k] = blk["S"]
        S[:, k, :k] = s[..., 0]
        S[:, k, k] = delta
        self._block = {
            "Z": Zb,
            "T": t[:, None] if blk is None else torch.cat([blk["T"], t[:, None]], 1),
            "W": w if blk is None else torch.cat([blk["W"], w], 2),  # E x N x k+1
            "S": S,
            "beta": torch.cat([beta2, (bnew / delta)[:, None, None]], 1),  # E x k+1 x 1
        }
        self.num_points += 1
        return True

    def _fold(self) -> None:
        """Merge the appended block into the factor (``O(N²)`` copy), for array access."""
        blk = self._block
        if blk is None:
            return
        N, k = self._L.shape[-1], blk["S"].shape[-1]
        L = torch.zeros(self.E, N + k, N + k, dtype=_DT)
        L[:, :N, :N], L[:, N:, :N], L[:, N:, N:] = self._L, blk["W"].mT, blk["S"]
        self._L, self._Zp = L, torch.cat([self._Zp, blk["Z"]])
        self._Tp = torch.cat([self._Tp, blk["T"]], 1)
        self._beta = torch.cat([self._beta, blk["beta"]], 1)
        self._K_inv = self._alpha = self._block = None
        self._decision_cache = None

    def _gram_of(self, h: Hypers, Z: torch.Tensor) -> torch.Tensor:
        """``K + diag(sn²)`` (``E x N x N``) on inputs ``Z``; squared distances by
        ``|a|² + |b|² − 2 a·b`` (one matrix product; rounding ~1e-16, clamped at 0)."""
        A = Z.unsqueeze(0) * torch.exp(-h.log_ls).unsqueeze(1)  # E x N x D, scaled inputs
        sq = (A * A).sum(-1)
        K = (A @ A.mT).mul_(-2.0).add_(sq.unsqueeze(-1)).add_(sq.unsqueeze(-2)).clamp_min_(0.0)
        K.diagonal(dim1=-2, dim2=-1).zero_()
        _exp_neg_half_(K)
        K.mul_(torch.exp(h.log_sf2)[:, None, None])
        K.diagonal(dim1=-2, dim2=-1).add_((self.config.noise_floor + torch.exp(h.log_sn2))[:, None])
        return K

    def predict_normalised(
        self, Z: np.ndarray, outputs: tuple[int, ...] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Predictive mean and variance (noise included) of the normalised ``Δx``.

        Args:
            Z: ``M x D`` normalised inputs.
            outputs: which outputs to compute (default all ``E``).

        Returns:
            ``M x len(outputs)`` means and variances.
        """
        if self.hypers is None:
            raise ModelError("the model has not been fitted yet")
        outputs = tuple(range(self.E)) if outputs is None else outputs
        Zt = torch.as_tensor(Z, dtype=_DT)
        blk = self._block
        mean = np.empty((len(Zt), len(outputs)))
        var = np.empty_like(mean)
        for j, e in enumerate(outputs):
            V1 = trsm(self._L[e], self.kernel(Zt, e).numpy().T)  # N x M
            mu, quad = V1.T @ self._beta[e, :, 0].numpy(), np.einsum("ij,ij->j", V1, V1)
            if blk is not None:
                ks2 = self.kernel(Zt, e, blk["Z"]).numpy()
                dm, dq = block_terms(blk, e, ks2, blk["W"][e].numpy().T @ V1)
                mu, quad = mu + dm, quad + dq
            mean[:, j] = mu
            var[:, j] = np.maximum(float(self.signal_var[e]) - quad, 0.0) + float(self.noise_var[e])
        return mean, var

    def kernel(self, Z: torch.Tensor, e: int, Ztr: torch.Tensor | None = None) -> torch.Tensor:
        """Cross-covariance ``k(Z, Ztr)`` of output ``e``, ``M x N`` (default ``Ztr``: the
        fitted points)."""
        ls = self.lengthscales[e]
        A, B = Z / ls, (self._Zp if Ztr is None else Ztr) / ls
        d = (A * A).sum(1)[:, None] + (B * B).sum(1)[None, :] - 2.0 * A @ B.T
        return self.signal_var[e] * torch.exp(-0.5 * d.clamp_min(0.0))

    def predict(
        self, x: np.ndarray, U: np.ndarray, outputs: tuple[int, ...] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distribution of the next state in physical units.

        Args:
            x: ``(ns,)`` current state, or ``M x ns`` states: without history ``ns = nx``;
                with history ``k`` the NARX state ``[x_t, x_{t-1}, u_{t-1}, …, u_{t-k}]``
                (see :meth:`augment`).
            U: ``M x nu`` candidate controls.
            outputs: state dimensions to predict (default all).

        Returns:
            ``M x len(outputs)`` mean next state and its variance (physical units).
        """
        U = np.asarray(U, float).reshape(-1, self.nu)
        x = np.asarray(x, float)
        outputs = tuple(range(self.E)) if outputs is None else outputs
        if x.shape[-1] != self.ns:
            raise ModelError(self._state_size_message(x.shape[-1]))
        if x.ndim == 1:
            m, v = self.predict_at_state(x, U, outputs)
            X = x[None, :]
        else:
            X = np.broadcast_to(x, (len(U), self.ns))
            m, v = self.predict_normalised(self.normalise_inputs(X, U), outputs)
        scale = self.x_scale[list(outputs)]
        return X[:, list(outputs)] + m * scale, v * scale**2

    def _state_size_message(self, n: int) -> str:
        if self.history:
            return (
                f"this model has history {self.history}: its state input has {self.ns} values "
                f"[x_t, x_t-1, u_t-1, ...] (GPDynamicsModel.augment), got {n}"
            )
        return f"expected a state of {self.ns} values, got {n}"

    @property
    def decisions(self) -> DecisionCache:
        """The decision cache of the current factor (built on first use, see
        :mod:`pmoloc.models.decision`)."""
        if self.hypers is None or getattr(self, "_L", None) is None:
            raise ModelError("the model has not been fitted yet")
        if self._decision_cache is None:
            self._decision_cache = DecisionCache(self)
        return self._decision_cache

    def prepare_candidates(
        self, U: np.ndarray | None = None, outputs: tuple[int, ...] | None = None
    ) -> None:
        """Build the decision cache's control expansions now -- right after a fit, so that
        no decision pays for them -- and, for a fixed candidate array ``U`` (``M x nu``, the
        grid), its basis. ``U=None``: candidates drawn anew each decision."""
        outputs = tuple(range(self.E)) if outputs is None else outputs
        self.decisions.prepare(outputs, U)

    def predict_at_state(
        self, x: np.ndarray, U: np.ndarray, outputs: tuple[int, ...]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Normalised ``Δx`` mean and variance for one state ``x`` (``(nx,)``) and ``M``
        controls ``U`` (``M x nu``), ``M x len(outputs)`` each, through the decision cache:
        the kernel factorises, ``k([x, u], z_i) = sf² a_i(x) b_i(u)``, and ``b`` is expanded
        once per fit (a Chebyshev series compressed to rank ``r`` ~ 10-30, error below
        1e-14), so a decision costs one triangular solve with ``r`` right-hand sides for any
        candidates, fixed or drawn anew (:mod:`pmoloc.models.decision`). Points appended
        since the fit (:meth:`append`) enter through their ``M x k`` block.
        """
        return self.decisions.predict(x, U, outputs)
