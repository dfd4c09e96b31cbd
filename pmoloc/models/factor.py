"""The factorised posterior of the GP dynamics model and its rank-one extension.

A fit leaves a :class:`PosteriorFactor`: the Cholesky factor ``L`` of ``K + diag(sn²)`` on
its points and ``β = L⁻¹ y``, read by the predictions and the decision cache
(:mod:`pmoloc.models.decision`). Points added between fits
(:meth:`~pmoloc.models.gp.GPDynamicsModel.append`) form an :class:`AppendedBlock` beside
it -- ``chol(K_all) = [[L, 0], [Wᵀ, S]]`` -- until :func:`fold` merges the two.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pmoloc.models.linalg import trsm

_DT = torch.float64


@dataclass(frozen=True, eq=False)
class PosteriorFactor:
    """One factorisation of the posterior, normalised units (read-only: a new fit or a fold
    makes a new one).

    Attributes:
        Z: ``N x D`` inputs.
        T: ``E x N`` targets.
        L: ``E x N x N`` lower Cholesky factor of ``K + diag(sn²)``.
        beta: ``E x N x 1``, ``L⁻¹ y``.
        lengthscales: ``E x D``.
        signal_var: ``E``, ``sf²``.
        noise_var: ``E``, ``sn²`` (the noise floor included).
    """

    Z: torch.Tensor
    T: torch.Tensor
    L: torch.Tensor
    beta: torch.Tensor
    lengthscales: torch.Tensor
    signal_var: torch.Tensor
    noise_var: torch.Tensor

    def kernel(self, Z: torch.Tensor, e: int, Ztr: torch.Tensor | None = None) -> torch.Tensor:
        """Cross-covariance ``k(Z, Ztr)`` of output ``e``, ``M x N`` (default ``Ztr``: the
        factor's points)."""
        ls = self.lengthscales[e]
        A, B = Z / ls, (self.Z if Ztr is None else Ztr) / ls
        d = (A * A).sum(1)[:, None] + (B * B).sum(1)[None, :] - 2.0 * A @ B.T
        return self.signal_var[e] * torch.exp(-0.5 * d.clamp_min(0.0))


@dataclass(frozen=True, eq=False)
class AppendedBlock:
    """The ``k`` points appended to a :class:`PosteriorFactor` since its fit.

    Attributes:
        Z: ``k x D`` inputs.
        T: ``E x k`` targets.
        W: ``E x N x k``, ``L⁻¹ K(Z_fit, Z)``.
        S: ``E x k x k`` lower Schur factor.
        beta: ``E x k x 1``, the block's part of ``chol(K_all)⁻¹ y``.
    """

    Z: torch.Tensor
    T: torch.Tensor
    W: torch.Tensor
    S: torch.Tensor
    beta: torch.Tensor

    def terms(self, e: int, ks2: np.ndarray, WV: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What the block adds to the mean and to ``k*ᵀ K⁻¹ k*``, output ``e``.

        With ``V1 = L⁻¹ k1ᵀ`` for the cross-covariances ``k1`` to the fitted points, those
        ``ks2`` (``M x k``) to the block and ``WV = Wᵀ V1`` (``k x M``): ``V2 = S⁻¹ (ks2ᵀ − WV)``;
        the mean gains ``V2ᵀ β2`` and the quadratic form ``|V2|²``
        (``chol(K_all)⁻¹ k*ᵀ = [V1; V2]``).

        Returns:
            ``M`` mean and ``M`` quadratic-form increments.
        """
        V2 = trsm(self.S[e], ks2.T - WV)  # k x M
        return V2.T @ self.beta[e, :, 0].numpy(), np.einsum("ij,ij->j", V2, V2)


def extend(
    factor: PosteriorFactor, block: AppendedBlock | None, z: torch.Tensor, t: torch.Tensor
) -> AppendedBlock | None:
    """``block`` with one more point, input ``z`` (``1 x D``) and target ``t`` (``E``): one
    row of ``[Wᵀ, S]`` and of ``β``, ``O(N² + N k)``. Predictions then equal those of a
    factorisation on all points at the same hyperparameters (to rounding).

    Returns:
        The new block, or ``None`` when the point is numerically redundant (its Schur
        complement below a thousandth of the noise variance: rounding would dominate).
    """
    E = factor.L.shape[0]
    Zb = z if block is None else torch.cat([block.Z, z])
    ls = factor.lengthscales[:, None, :]
    d2 = (((Zb[None] - z[None]) / ls) ** 2).sum(-1)  # E x k+1, to the block incl. itself
    c = factor.signal_var[:, None] * torch.exp(-0.5 * d2)
    b = factor.signal_var[:, None] * torch.exp(
        -0.5 * (((factor.Z[None] - z[None]) / ls) ** 2).sum(-1)
    )
    w = torch.linalg.solve_triangular(factor.L, b.unsqueeze(-1), upper=False)  # E x N x 1
    if block is None:
        s = torch.zeros(E, 0, 1, dtype=_DT)
        beta2 = torch.zeros(E, 0, 1, dtype=_DT)
    else:
        rhs = c[:, :-1, None] - block.W.mT @ w
        s = torch.linalg.solve_triangular(block.S, rhs, upper=False)  # E x k x 1
        beta2 = block.beta
    delta2 = c[:, -1] + factor.noise_var - (w**2).sum((1, 2)) - (s**2).sum((1, 2))
    if not bool((delta2 > 1e-3 * factor.noise_var).all()):
        return None
    delta = delta2.sqrt()
    bnew = t - (w[..., 0] * factor.beta[..., 0]).sum(1) - (s[..., 0] * beta2[..., 0]).sum(1)
    k = s.shape[1]
    S = torch.zeros(E, k + 1, k + 1, dtype=_DT)
    if block is not None:
        S[:, :k, :k] = block.S
    S[:, k, :k] = s[..., 0]
    S[:, k, k] = delta
    return AppendedBlock(
        Z=Zb,
        T=t[:, None] if block is None else torch.cat([block.T, t[:, None]], 1),
        W=w if block is None else torch.cat([block.W, w], 2),  # E x N x k+1
        S=S,
        beta=torch.cat([beta2, (bnew / delta)[:, None, None]], 1),  # E x k+1 x 1
    )


def fold(factor: PosteriorFactor, block: AppendedBlock) -> PosteriorFactor:
    """The factor on all points, the block merged in (an ``O(N²)`` copy, no arithmetic)."""
    E, N, k = factor.L.shape[0], factor.L.shape[-1], block.S.shape[-1]
    L = torch.zeros(E, N + k, N + k, dtype=_DT)
    L[:, :N, :N], L[:, N:, :N], L[:, N:, N:] = factor.L, block.W.mT, block.S
    return PosteriorFactor(
        Z=torch.cat([factor.Z, block.Z]),
        T=torch.cat([factor.T, block.T], 1),
        L=L,
        beta=torch.cat([factor.beta, block.beta], 1),
        lengthscales=factor.lengthscales,
        signal_var=factor.signal_var,
        noise_var=factor.noise_var,
    )
