"""A sparse (FITC) view of a fitted GP for fast moment matching: pilco-matlab's ``gp1``.

Moment matching costs ``E(E+1)/2`` matrices of ``N x N`` exponentials per input (see
:func:`pmoloc.models.moments.gp_moments`). pilco-matlab bounds that cost with the FITC
approximation (Snelson & Ghahramani 2006) when the data outnumber its ``m`` inducing inputs
(``gp/train.m``, ``gp/gp1.m``): the hyperparameters stay the full GP's; the ``m`` inducing
inputs, initialised from the data, are fitted to the FITC marginal likelihood; moment matching
then runs on the ``m`` inducing inputs with

    β = B⁻¹ K_mn Λ⁻¹ y,     K⁻¹ ↦ K_mm⁻¹ − B⁻¹,
    B = K_mm + K_mn Λ⁻¹ K_nm,   Λ = diag(K_nn − Q_nn) + σn² I,   Q_nn = K_nm K_mm⁻¹ K_mn,

which are the weights and the "inverse" of ``gp1.m``'s cache: the same moment-matching code
(:func:`~pmoloc.models.moments.se_moments_batch`) then costs ``m²`` instead of ``N²``.

Here the inducing inputs are shared by the outputs (pilco's ``uE = 1``), initialised by
farthest-point selection in the lengthscale-scaled inputs (deterministic; pilco draws a
random subset) and fitted by L-BFGS on the FITC negative log marginal likelihood summed over
the outputs, :data:`FIT_ITERATIONS` iterations (pilco: 1000–3000 line searches; ours
converge in fewer on these 3-input models). ``tests/test_mpc.py`` measures the moments
against the exact GP's.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from pmoloc.errors import ModelError
from pmoloc.models.linalg import jittered_cholesky
from pmoloc.models.moments.posterior import SEPosterior

_DT = torch.float64
FIT_ITERATIONS = 100  #: L-BFGS iterations fitting the inducing inputs


def farthest_points(Xs: np.ndarray, m: int) -> np.ndarray:
    """Indices of ``m`` rows of ``Xs`` chosen greedily, each the farthest from those chosen,
    starting from the row nearest the centroid (deterministic)."""
    first = int(np.argmin(((Xs - Xs.mean(0)) ** 2).sum(1)))
    chosen = [first]
    d = ((Xs - Xs[first]) ** 2).sum(1)
    for _ in range(m - 1):
        k = int(np.argmax(d))
        chosen.append(k)
        d = np.minimum(d, ((Xs - Xs[k]) ** 2).sum(1))
    return np.array(chosen)


def _sqdist(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """Squared distances between the rows of ``A`` and ``B`` (batched; smooth at zero)."""
    d = (A * A).sum(-1)[..., :, None] + (B * B).sum(-1)[..., None, :] - 2.0 * A @ B.mT
    return d.clamp_min(0.0)


def _factors(Z, X, T, ls, sf2, sn2, jitter=(1e-9, 1e-2)):
    """Per output: ``L = chol(K_mm)``, ``Vs = L⁻¹K_mn Λ^-½``, ``La = chol(I + Vs Vsᵀ)``,
    ``ys = Λ^-½ y``, ``Λ`` (the shapes carry the output first). ``K_mm`` is factorised as
    the model's Gram matrices are: exactly, or with the smallest jitter that succeeds
    (``jitter``: the first and the largest tried; pilco adds a fixed 1e-6)."""
    Zs, Xs = Z[None] / ls[:, None], X[None] / ls[:, None]  # E x m x D, E x N x D
    s = sf2[:, None, None]
    Kmm = s * torch.exp(-0.5 * _sqdist(Zs, Zs))
    Kmn = s * torch.exp(-0.5 * _sqdist(Zs, Xs))
    L, _ = jittered_cholesky(Kmm, *jitter)
    V = torch.linalg.solve_triangular(L, Kmn, upper=False)
    lam = (sf2[:, None] - V.square().sum(1)).clamp_min(0.0) + sn2[:, None]  # E x N
    Vs = V / lam.sqrt()[:, None]
    A = torch.eye(len(Z), dtype=_DT) + Vs @ Vs.mT
    La = torch.linalg.cholesky(A)
    return L, Vs, La, T / lam.sqrt(), lam


def fitc_nlml(Z, X, T, ls, sf2, sn2, jitter=(1e-9, 1e-2)) -> torch.Tensor:
    """The FITC negative log marginal likelihood, summed over the ``E`` outputs:
    ``−log N(y; 0, Q_nn + Λ)`` through the ``m x m`` factors (Woodbury)."""
    _, Vs, La, ys, lam = _factors(Z, X, T, ls, sf2, sn2, jitter)
    c = torch.linalg.solve_triangular(La, (Vs @ ys[..., None]), upper=False)[..., 0]
    N = X.shape[0]
    fit = 0.5 * (ys.square().sum() - c.square().sum())
    logdet = La.diagonal(dim1=-2, dim2=-1).log().sum() + 0.5 * lam.log().sum()
    return fit + logdet + 0.5 * N * len(sf2) * math.log(2 * math.pi)


def fit_inducing(model, m: int, iterations: int = FIT_ITERATIONS) -> torch.Tensor:
    """``m x D`` inducing inputs for a fitted model (normalised units), hyperparameters fixed."""
    from scipy.optimize import minimize

    X, T = model.train_inputs, model.train_targets
    ls, sf2, sn2 = model.lengthscales, model.signal_var, model.noise_var
    jitter = (model.config.jitter, model.config.max_jitter)
    scale = ls.prod(0) ** (1.0 / ls.shape[0])  # one metric for the shared inputs
    Z0 = X[farthest_points((X / scale).numpy(), m)].clone()

    def fun(z: np.ndarray) -> tuple[float, np.ndarray]:
        Z = torch.from_numpy(z).reshape(Z0.shape).requires_grad_(True)
        value = fitc_nlml(Z, X, T, ls, sf2, sn2, jitter)
        (grad,) = torch.autograd.grad(value, Z)
        return float(value.detach()), grad.numpy().ravel()

    start = fun(Z0.numpy().ravel())[0]
    try:
        result = minimize(
            fun, Z0.numpy().ravel(), jac=True, method="L-BFGS-B", options={"maxiter": iterations}
        )
    except ModelError:  # inducing inputs driven onto each other: keep the initial ones
        return Z0
    ok = np.isfinite(result.fun) and result.fun <= start
    return torch.from_numpy(result.x).reshape(Z0.shape) if ok else Z0


def fitc_posterior(model, Z: torch.Tensor) -> SEPosterior:
    """The FITC posterior of ``model``'s data (all of it, points appended online included)
    on inducing inputs ``Z``, as moment matching needs it (``gp1.m``'s ``beta``, ``iK2``)."""
    X, T = model.train_inputs, model.train_targets
    ls, sf2, sn2 = model.lengthscales, model.signal_var, model.noise_var
    L, Vs, La, ys, _ = _factors(
        Z, X, T, ls, sf2, sn2, (model.config.jitter, model.config.max_jitter)
    )
    c = torch.linalg.solve_triangular(La, (Vs @ ys[..., None]), upper=False)
    LLa = L @ La  # B = L A Lᵀ = (L La)(L La)ᵀ
    beta = torch.linalg.solve_triangular(LLa.mT, c, upper=True)[..., 0]
    iKmm, iB = torch.cholesky_inverse(L), torch.cholesky_inverse(LLa)
    iK2 = iKmm - iB
    K_inv = 0.5 * (iK2 + iK2.mT)
    return SEPosterior(
        inputs=Z, beta=beta, lengthscales=ls, signal_var=sf2, K_inv=K_inv, noise_var=sn2
    )
