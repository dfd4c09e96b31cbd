"""Gaussian-process dynamics model (paper Section II, DESIGN.md §4).

One GP per state dimension, batched over the ``E = nx`` outputs, on the normalised input
``z = [x, u]`` (``N x D``, ``D = nx + nu``) with the normalised one-step change ``Δx`` as
target (``N x E``). Kernel: squared exponential with ARD lengthscales and an output scale;
Gaussian likelihood with a noise floor; float64 throughout.

The model is defined as a GPyTorch ``ExactGP`` (:class:`BatchedExactGP`, the reference
implementation, also used by ``trainer="gpytorch"``). The default ``trainer="analytic"``
maximises *the same* objective -- the exact log marginal likelihood plus a PILCO-style
hyperparameter curb -- with closed-form gradients, which avoids back-propagating through the
Cholesky factorisation (about 5x faster here; ``tests/test_gp.py`` checks both agree).

Normalisation: each input and target is divided by its physical range (DESIGN §3), so
lengthscales, the noise floor, ``sigma_c`` and ``lambda`` mean the same on every actuator.

After every fit the posterior is factorised once (``K⁻¹`` and ``α = K⁻¹ y``) and cached, so
a prediction for ``M`` candidates costs two ``M x N`` kernel evaluations and one
``M x N x N`` product -- no GPyTorch call on the decision path.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import gpytorch
import numpy as np
import torch
import torch._dynamo  # noqa: F401  torch.optim imports it lazily on first use (~1.5 s): pay it here

from pmoloc.errors import ModelError

torch.set_default_dtype(torch.float64)
# One intra-op thread by default ($PMOLOC_TORCH_THREADS overrides). The matrices here are
# small (N <= a few thousand): with torch's default of one OpenMP thread per core, a second
# busy process (a parallel sweep job, a background learner, another user) makes the spinning
# OpenMP workers fight for the cores, and a run that takes 0.6 s took 24 s (measured here, 2
# cores); one thread costs at most ~10 % on an idle machine.
torch.set_num_threads(int(os.environ.get("PMOLOC_TORCH_THREADS", "1")))
_DT = torch.float64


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
        trainer: ``"analytic"`` (closed-form gradients) or ``"gpytorch"`` (autograd
            through GPyTorch's ``ExactMarginalLogLikelihood``).
        max_points: data budget: with more transitions, the GP is fitted on the newest half
            of the budget plus a space-filling (greedy farthest-point) subset of the older
            ones, so the cost of a fit stops growing (``None``: all data).
    """

    noise_floor: float = 1e-6
    jitter: float = 1e-9
    max_jitter: float = 1e-2
    first_iters: int = 60
    refit_iters: int = 5
    lengthscale_curb: float = 100.0
    snr_curb: float = 1000.0
    curb_power: int = 30
    trainer: str = "analytic"
    max_points: int | None = 1000

    def __post_init__(self) -> None:
        from pmoloc.errors import ConfigError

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


def budget_subset(Z: np.ndarray, budget: int) -> np.ndarray:
    """Indices (sorted) of ``budget`` rows of ``Z`` (``N x D``, oldest first): the newest
    ``budget // 2`` -- the model must follow the actuator as it changes -- plus a greedy
    farthest-point selection of the older rows, which covers the visited input space with
    as few points as possible (near-duplicates from holding a set-point go first)."""
    n_recent = budget // 2
    recent = np.arange(len(Z) - n_recent, len(Z))
    old = Z[: len(Z) - n_recent]
    d = np.full(len(old), np.inf)
    for chunk in np.array_split(Z[recent], max(1, n_recent // 256)):  # distance to the recent
        d = np.minimum(d, ((old[:, None, :] - chunk[None, :, :]) ** 2).sum(-1).min(1))
    picks = np.empty(budget - n_recent, dtype=int)
    for k in range(len(picks)):
        j = int(np.argmax(d))
        picks[k] = j
        d = np.minimum(d, ((old - old[j]) ** 2).sum(1))
        d[j] = -1.0
    return np.sort(np.concatenate([picks, recent]))


def _low_rank(b: torch.Tensor, rtol: float = 1e-14) -> tuple[torch.Tensor, torch.Tensor] | None:
    """``b ≈ P Q`` keeping singular values above ``rtol`` of the largest; ``None`` when that
    saves nothing (rank above a third of ``min(M, N)``)."""
    Uf, S, Vh = torch.linalg.svd(b, full_matrices=False)
    r = int((S > rtol * S[0]).sum()) if len(S) else 0
    if r == 0 or 3 * r > min(b.shape):
        return None
    return Uf[:, :r] * S[:r], Vh[:r]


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
        self.E, self.D = self.nx, self.nx + self.nu
        self.hypers: Hypers | None = None
        self._candidate_cache = None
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
        return new

    # ----------------------------------------------------------------- normalisation
    def normalise_inputs(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``N x nx`` states and ``N x nu`` controls -> ``N x D`` normalised inputs."""
        return np.hstack([(X - self.x_low) / self.x_scale, (U - self.u_low) / self.u_scale])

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
        Zn = self.normalise_inputs(X, U)
        budget = self.config.max_points
        if budget is not None and len(Zn) > budget:
            keep = budget_subset(Zn, budget)
            Zn, X, Y = Zn[keep], X[keep], Y[keep]
        Z = torch.as_tensor(Zn, dtype=_DT)
        T = torch.as_tensor((Y - X) / self.x_scale, dtype=_DT).T.contiguous()  # E x N
        self._Z, self._T = Z, T
        self._sqdiff = ((Z.T.unsqueeze(-1) - Z.T.unsqueeze(-2)) ** 2).reshape(self.D, -1)
        self._log_spread = torch.log(Z.std(0).clamp_min(1e-3))  # D

        best, best_val = None, math.inf
        if self.hypers is not None:  # warm start from the last fit
            best, best_val = self._optimise(self.hypers, self.config.refit_iters)
        if not math.isfinite(best_val):  # cold start (first fit, or the warm start failed)
            best, best_val = self._optimise(self._default_hypers(T), self.config.first_iters)
        if not math.isfinite(best_val):
            raise ModelError("marginal likelihood is not finite at any start; check the data")
        self.hypers, self.last_nll = best, best_val
        self.num_points = len(Z)
        self._factorise()

    def _default_hypers(self, T: torch.Tensor) -> Hypers:
        var = T.var(1).clamp_min(10 * self.config.noise_floor)
        return Hypers(
            log_ls=self._log_spread.expand(self.E, self.D).clone(),
            log_sf2=torch.log(var),
            log_sn2=torch.log(var / 100.0),
        )

    def _optimise(self, h0: Hypers, iters: int) -> tuple[Hypers, float]:
        """Minimise the penalised negative log marginal likelihood from ``h0``."""
        theta = h0.flat().clone().requires_grad_(True)
        opt = torch.optim.LBFGS(
            [theta],
            lr=1.0,
            max_iter=max(iters, 1),
            line_search_fn="strong_wolfe",
            tolerance_grad=1e-6,
            tolerance_change=1e-10,
        )
        objective = (
            self._objective_analytic
            if self.config.trainer == "analytic"
            else (self._objective_gpytorch)
        )
        best = [math.inf, theta.detach().clone()]

        def closure():
            opt.zero_grad()
            val, grad = objective(theta.detach())
            if not math.isfinite(val):  # steer the line search away from a bad region
                val, grad = 1e10, torch.zeros_like(theta)
            elif val < best[0]:
                best[0], best[1] = val, theta.detach().clone()
            theta.grad = grad
            return torch.tensor(val, dtype=_DT)

        if iters > 0:
            try:
                opt.step(closure)
            except ModelError:
                pass  # keep the best point the line search visited
        if not math.isfinite(best[0]):
            val, _ = objective(theta.detach())
            best = [val, theta.detach().clone()]
        return Hypers.unflat(best[1], self.E, self.D), best[0]

    def _penalty(self, h: Hypers) -> tuple[torch.Tensor, Hypers]:
        """PILCO's ``hypCurb``: a steep wall keeping lengthscales within ``lengthscale_curb``
        of the input spread and the signal-to-noise ratio below ``snr_curb``."""
        c, p = self.config, self.config.curb_power
        a = (h.log_ls - self._log_spread) / math.log(c.lengthscale_curb)
        sn2 = c.noise_floor + torch.exp(h.log_sn2)
        b = 0.5 * (h.log_sf2 - torch.log(sn2)) / math.log(c.snr_curb)
        val = (a**p).sum() + (b**p).sum()
        g_ls = p * a ** (p - 1) / math.log(c.lengthscale_curb)
        g_b = p * b ** (p - 1) * 0.5 / math.log(c.snr_curb)
        g_sn = -g_b * torch.exp(h.log_sn2) / sn2
        return val, Hypers(g_ls, g_b, g_sn)

    def _gram(self, h: Hypers) -> tuple[torch.Tensor, torch.Tensor]:
        """Noise-free Gram matrices ``Kf`` and ``K = Kf + diag(sn2)`` (``E x N x N``)."""
        N = self._T.shape[1]
        inv_ls2 = torch.exp(-2.0 * h.log_ls)  # E x D
        Kf = torch.exp(-0.5 * (inv_ls2 @ self._sqdiff)).reshape(self.E, N, N)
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
        Kinv = torch.cholesky_inverse(L)
        self._last_factor = (theta.clone(), alpha, Kinv, jitter)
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

    def _gpytorch_model(self, h: Hypers) -> BatchedExactGP:
        """A GPyTorch model carrying hyperparameters ``h`` as differentiable tensors."""
        lik = gpytorch.likelihoods.GaussianLikelihood(
            batch_shape=torch.Size([self.E]),
            noise_constraint=gpytorch.constraints.GreaterThan(0.0),
        )
        Zb = self._Z.unsqueeze(0).expand(self.E, *self._Z.shape)
        gp = BatchedExactGP(Zb, self._T, lik)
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
            gp = self._gpytorch_model(self.hypers)
        gp.eval()
        return gp

    # ----------------------------------------------------------------- posterior
    def _factorise(self) -> None:
        """Cache ``K⁻¹`` and ``α`` of the fitted posterior (numpy, float64)."""
        h = self.hypers
        theta = h.flat()
        cached = getattr(self, "_last_factor", None)
        if cached is not None and torch.equal(cached[0], theta):
            _, alpha, Kinv, self.jitter_used = cached
        else:
            _, K = self._gram(h)
            L, self.jitter_used = _cholesky(K, self.config.jitter, self.config.max_jitter)
            alpha = torch.cholesky_solve(self._T.unsqueeze(-1), L).squeeze(-1)
            Kinv = torch.cholesky_inverse(L)
        self._last_factor = None
        # Cached posterior, torch tensors: one threading runtime (torch's) on the whole hot
        # path -- mixing numpy's OpenBLAS pool with torch's OpenMP pool made both spin-wait
        # for the same two cores (2.4x slower here).
        self.lengthscales = torch.exp(h.log_ls)  # E x D
        self.signal_var = torch.exp(h.log_sf2)  # E
        self.noise_var = self.config.noise_floor + torch.exp(h.log_sn2)  # E
        self.train_inputs = self._Z  # N x D
        self.alpha = alpha  # E x N
        self.K_inv = Kinv  # E x N x N
        self._candidate_cache = None  # control factor of the kernel for a candidate array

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
        mean = torch.empty((len(Zt), len(outputs)), dtype=_DT)
        var = torch.empty_like(mean)
        for j, e in enumerate(outputs):
            ks = self.kernel(Zt, e)  # M x N
            mean[:, j] = ks @ self.alpha[e]
            quad = ((ks @ self.K_inv[e]) * ks).sum(1)
            var[:, j] = (self.signal_var[e] - quad).clamp_min(0.0) + self.noise_var[e]
        return mean.numpy(), var.numpy()

    def kernel(self, Z: torch.Tensor, e: int) -> torch.Tensor:
        """Cross-covariance ``k(Z, Z_train)`` of output ``e``, ``M x N``."""
        ls = self.lengthscales[e]
        A, B = Z / ls, self.train_inputs / ls
        d = (A * A).sum(1)[:, None] + (B * B).sum(1)[None, :] - 2.0 * A @ B.T
        return self.signal_var[e] * torch.exp(-0.5 * d.clamp_min(0.0))

    def predict(
        self, x: np.ndarray, U: np.ndarray, outputs: tuple[int, ...] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distribution of the next state in physical units.

        Args:
            x: ``(nx,)`` current state, or ``M x nx`` states.
            U: ``M x nu`` candidate controls.
            outputs: state dimensions to predict (default all).

        Returns:
            ``M x len(outputs)`` mean next state and its variance (physical units).
        """
        U = np.asarray(U, float).reshape(-1, self.nu)
        x = np.asarray(x, float)
        outputs = tuple(range(self.E)) if outputs is None else outputs
        if x.ndim == 1:
            m, v = self.predict_at_state(x, U, outputs)
            X = x[None, :]
        else:
            X = np.broadcast_to(x, (len(U), self.nx))
            m, v = self.predict_normalised(self.normalise_inputs(X, U), outputs)
        scale = self.x_scale[list(outputs)]
        return X[:, list(outputs)] + m * scale, v * scale**2

    def predict_at_state(
        self, x: np.ndarray, U: np.ndarray, outputs: tuple[int, ...]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Normalised ``Δx`` mean and variance for one state ``x`` and ``M`` controls ``U``.

        The SE-ARD kernel factorises, ``k([x, u], z_i) = sf² · a_i(x) · b_i(u)``: the
        ``M x N`` control factor ``b`` depends only on the candidates and the data, so it is
        cached while the same candidate array is passed after a fit (the grid). From its
        second use the cached factor is also compressed, ``b ≈ P Q`` (truncated SVD, singular
        values below 1e-14 of the largest dropped: exact to rounding), and a decision costs
        ``r N² + M r²`` instead of ``M N²`` (``r`` ~ 10–40: ``b`` is smooth in ``u``).
        """
        if self.hypers is None:
            raise ModelError("the model has not been fitted yet")
        xs = torch.as_tensor((x - self.x_low) / self.x_scale, dtype=_DT)
        Xtr, Utr = self.train_inputs[:, : self.nx], self.train_inputs[:, self.nx :]
        cache = self._candidate_cache
        if cache is None or cache[0].shape != U.shape or not np.array_equal(cache[0], U):
            Ut = torch.as_tensor((U - self.u_low) / self.u_scale, dtype=_DT)
            b = {}
            for e in range(self.E):
                ls = self.lengthscales[e, self.nx :]
                d = (((Ut[:, None, :] - Utr[None, :, :]) / ls) ** 2).sum(-1)
                b[e] = torch.exp(-0.5 * d)
            cache = self._candidate_cache = [U.copy(), b, None]
        elif cache[2] is None:  # reused: compress the control factor once
            cache[2] = {e: _low_rank(cache[1][e]) for e in range(self.E)}
        b, low = cache[1], cache[2]
        mean = np.empty((len(U), len(outputs)))
        var = np.empty_like(mean)
        for j, e in enumerate(outputs):
            ls = self.lengthscales[e, : self.nx]
            a = torch.exp(-0.5 * (((xs - Xtr) / ls) ** 2).sum(-1)) * self.signal_var[e]
            if low is not None and low[e] is not None:
                P, Q = low[e]  # ks = P (Q diag(a))
                Qa = Q * a
                mean[:, j] = (P @ (Qa @ self.alpha[e])).numpy()
                quad = ((P @ (Qa @ self.K_inv[e] @ Qa.T)) * P).sum(1)
            else:
                ks = b[e] * a  # M x N
                mean[:, j] = (ks @ self.alpha[e]).numpy()
                quad = ((ks @ self.K_inv[e]) * ks).sum(1)
            var[:, j] = ((self.signal_var[e] - quad).clamp_min(0.0) + self.noise_var[e]).numpy()
        return mean, var
