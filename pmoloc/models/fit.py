"""The hyperparameter fit of the GP dynamics model: the exact negative log marginal
likelihood per point plus PILCO's hyperparameter curb, minimised by L-BFGS (docs/method.md).

The default ``trainer="analytic"`` computes the objective's gradient in closed form, which
avoids back-propagating through the Cholesky factorisation; ``trainer="gpytorch"`` takes the
same objective through GPyTorch's ``ExactMarginalLogLikelihood`` and autograd
(:mod:`pmoloc.models.reference`; ``tests/test_gp.py`` checks both agree to rounding).
"""

from __future__ import annotations

import math

import gpytorch
import numpy as np
import torch

from pmoloc.errors import ModelError
from pmoloc.models.hypers import Hypers
from pmoloc.models.linalg import cholesky_inverse, exp_neg_half_, jittered_cholesky
from pmoloc.models.options import GPConfig
from pmoloc.models.reference import gpytorch_model


class MarginalLikelihood:
    """The penalised objective of one fit, on the points its hyperparameters are learned on.

    Args:
        Z: ``N x D`` normalised inputs.
        T: ``E x N`` normalised targets (contiguous).
        config: the model's options (noise floor, jitter, curbs, trainer).

    Attributes:
        log_spread: ``D`` log standard deviations of the inputs (floored at 1e-3): the
            scale the lengthscale curb and the cold start refer to.
        last_factor: ``(theta, L, alpha, K_inv, jitter)`` of the last analytic evaluation,
            so the model need not factorise the optimum again (``None``: none yet).
    """

    def __init__(self, Z: torch.Tensor, T: torch.Tensor, config: GPConfig) -> None:
        self.Z, self.T, self.config = Z, T, config
        self.E, self.D = T.shape[0], Z.shape[1]
        self.sqdiff = ((Z.T.unsqueeze(-1) - Z.T.unsqueeze(-2)) ** 2).reshape(self.D, -1)
        self.log_spread = torch.log(Z.std(0).clamp_min(1e-3))  # D
        self.last_factor: tuple | None = None

    def fit(self, start: Hypers | None) -> tuple[Hypers, float]:
        """The best hyperparameters found and their objective value: warm-started from
        ``start`` (``refit_iters``), else, or if that fails, from :meth:`default_hypers`
        (``first_iters``).

        Raises:
            ModelError: the objective is not finite at any start.
        """
        c = self.config
        best, best_val = None, math.inf
        if start is not None:  # warm start from the last fit
            best, best_val = self.optimise(start, c.refit_iters)
        if not math.isfinite(best_val):  # cold start (first fit, or the warm start failed)
            best, best_val = self.optimise(self.default_hypers(), c.first_iters)
        if not math.isfinite(best_val):
            raise ModelError("marginal likelihood is not finite at any start; check the data")
        return best, best_val

    def default_hypers(self) -> Hypers:
        """The cold start: lengthscales at the input spread, signal variance at the target
        variance, noise at a hundredth of it."""
        var = self.T.var(1).clamp_min(10 * self.config.noise_floor)
        return Hypers(
            log_ls=self.log_spread.expand(self.E, self.D).clone(),
            log_sf2=torch.log(var),
            log_sn2=torch.log(var / 100.0),
        )

    def optimise(self, h0: Hypers, iters: int) -> tuple[Hypers, float]:
        """Minimise the penalised negative log marginal likelihood from ``h0``.

        SciPy's L-BFGS-B (unbounded) with at most ``iters`` iterations and ``1.25 * iters``
        objective evaluations, stopping at a largest gradient component below 1e-6. (Not
        ``torch.optim.LBFGS``: every torch optimiser imports ``torch._dynamo`` on first use,
        about a second of a short run.) The best point evaluated is returned, also when the
        search stops on an error (:class:`ModelError`, a failed factorisation).
        """
        from scipy.optimize import minimize

        objective = self.analytic if self.config.trainer == "analytic" else self.gpytorch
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
            options = {
                "maxiter": iters,
                "maxfun": max(iters * 5 // 4, 1),
                "gtol": 1e-6,
                "ftol": 1e-12,
                "maxcor": 20,
            }
            try:
                minimize(fun, theta0.numpy(), jac=True, method="L-BFGS-B", options=options)
            except ModelError:
                pass  # keep the best point the line search visited
        if not math.isfinite(best[0]):
            val, _ = objective(theta0)
            best = [val, theta0]
        return Hypers.unflat(best[1], self.E, self.D), best[0]

    def penalty(self, h: Hypers) -> tuple[torch.Tensor, Hypers]:
        """PILCO's ``hypCurb`` and its gradient: a steep wall keeping lengthscales within
        ``lengthscale_curb`` of the input spread and the signal-to-noise ratio below
        ``snr_curb``, weighted for the per-point objective ``NLL / N`` (``curb_weight``)."""
        c, p = self.config, self.config.curb_power
        a = (h.log_ls - self.log_spread) / math.log(c.lengthscale_curb)
        sn2 = c.noise_floor + torch.exp(h.log_sn2)
        b = 0.5 * (h.log_sf2 - torch.log(sn2)) / math.log(c.snr_curb)
        w = 1.0 / self.T.shape[1] if c.curb_weight == "total" else 1.0  # of NLL / N
        val = w * ((a**p).sum() + (b**p).sum())
        g_ls = w * p * a ** (p - 1) / math.log(c.lengthscale_curb)
        g_b = w * p * b ** (p - 1) * 0.5 / math.log(c.snr_curb)
        g_sn = -g_b * torch.exp(h.log_sn2) / sn2
        return val, Hypers(g_ls, g_b, g_sn)

    def gram(self, h: Hypers) -> tuple[torch.Tensor, torch.Tensor]:
        """Noise-free Gram matrices ``Kf`` and ``K = Kf + diag(sn2)`` (``E x N x N``)."""
        N = self.T.shape[1]
        inv_ls2 = torch.exp(-2.0 * h.log_ls)  # E x D
        Kf = exp_neg_half_(inv_ls2 @ self.sqdiff).reshape(self.E, N, N)
        Kf.mul_(torch.exp(h.log_sf2)[:, None, None])
        K = Kf.clone()
        K.diagonal(dim1=-2, dim2=-1).add_((self.config.noise_floor + torch.exp(h.log_sn2))[:, None])
        return Kf, K

    def analytic(self, theta: torch.Tensor) -> tuple[float, torch.Tensor]:
        """Penalised NLL / N and its gradient with respect to ``theta``, in closed form.

        ``dNLL/dθ = ½ Σᵢⱼ Wᵢⱼ ∂Kᵢⱼ/∂θ`` with ``W = K⁻¹ − ααᵀ``; ``∂K/∂log ℓ_d = Kf ⊙ Δ²_d / ℓ_d²``,
        ``∂K/∂log sf² = Kf``, ``∂K/∂log sn² = exp(log sn²) I``. The factorisation of each
        evaluation is kept in :attr:`last_factor`.
        """
        h = Hypers.unflat(theta, self.E, self.D)
        T, N = self.T, self.T.shape[1]
        Kf, K = self.gram(h)
        try:
            L, jitter = jittered_cholesky(K, self.config.jitter, self.config.max_jitter)
        except ModelError:
            return math.inf, torch.zeros_like(theta)
        alpha = torch.cholesky_solve(T.unsqueeze(-1), L).squeeze(-1)  # E x N
        nll = 0.5 * (T * alpha).sum(-1) + torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
        nll = nll + 0.5 * N * math.log(2 * math.pi)
        Kinv = cholesky_inverse(L)
        self.last_factor = (theta.clone(), L, alpha, Kinv, jitter)
        W = Kinv - alpha.unsqueeze(-1) * alpha.unsqueeze(-2)
        WK = (W * Kf).reshape(self.E, N * N)
        g_ls = 0.5 * (WK @ self.sqdiff.T) * torch.exp(-2.0 * h.log_ls)
        g_sf2 = 0.5 * WK.sum(-1)
        g_sn2 = 0.5 * torch.diagonal(W, dim1=-2, dim2=-1).sum(-1) * torch.exp(h.log_sn2)
        pen, gp = self.penalty(h)
        val = nll.sum() / N + pen
        grad = Hypers(g_ls / N + gp.log_ls, g_sf2 / N + gp.log_sf2, g_sn2 / N + gp.log_sn2)
        return float(val), grad.flat()

    def gpytorch(self, theta: torch.Tensor) -> tuple[float, torch.Tensor]:
        """The same objective through GPyTorch's exact marginal likelihood and autograd."""
        theta = theta.clone().requires_grad_(True)
        h = Hypers.unflat(theta, self.E, self.D)
        gp = gpytorch_model(h, self.Z, self.T, self.config.noise_floor)
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(gp.likelihood, gp)
        gp.train()
        with (
            gpytorch.settings.max_cholesky_size(10**9),
            gpytorch.settings.cholesky_jitter(self.config.jitter),
        ):
            try:
                nll = -mll(gp(*gp.train_inputs), self.T).sum()  # mll is already / N
            except Exception:  # NotPSDError and friends
                return math.inf, torch.zeros_like(theta)
        pen, _ = self.penalty(h)
        val = nll + pen  # GPyTorch's -mll is already divided by N, 2π term included
        (grad,) = torch.autograd.grad(val, theta)
        return float(val.detach()), grad
