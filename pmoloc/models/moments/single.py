"""Moments of an SE-kernel GP at one Gaussian input (pilco-matlab's ``gp0`` / ``gp2``):
:func:`gp_moments`, its numpy forward pass and its closed-form vector-Jacobian product, joined
as one autograd node."""

from __future__ import annotations

import numpy as np
import torch

from pmoloc.errors import ModelError
from pmoloc.models.moments.posterior import Prepared, SEPosterior

_sum = np.add.reduce  # ndarray.sum without its Python wrapper (many small calls here)


def _sym(A: np.ndarray) -> np.ndarray:
    return 0.5 * (A + A.swapaxes(-1, -2))


def se_moments_forward(m, S, X, beta, pre: Prepared):
    """The moments of :func:`gp_moments` in numpy, and what :func:`se_moments_backward` needs.

    The ``N x N`` work is three passes for every pair, on storage the posterior keeps
    (``pre.work``: a fresh multi-megabyte array per call costs page faults): the exponent (one
    batched product), its ``exp``, and one product ``(W ⊙ Q) [v, 1]`` that gives the second
    moment and, saved, the gradient's ``Σ_k (W ⊙ Q)_nk v_k``. For the pairs ``a = b`` the
    matrix is symmetric and the gradient needs no further pass; for ``a < b`` the transposed
    product ``(W ⊙ Q)ᵀ [u, 1]`` the gradient needs is taken here too, while ``W ⊙ Q`` is in
    cache, so no ``N x N`` matrix outlives the call. The products are numpy's (its BLAS), whose
    ``N x N`` by ``N x (D + 1)`` products run several times faster than torch's ``bmm``.

    Args:
        m: ``D`` mean, S: ``D x D`` symmetric covariance of the input; X: ``N x D`` inputs;
        beta: ``E x N``; pre: ``Prepared.of`` the posterior (its lengthscales).

    Returns:
        ``(M, V, C, cache)``: ``E``, ``E x E``, ``D x E`` arrays and the saved intermediates.
    """
    a, b = pre.a, pre.b
    E, D = pre.ls.shape
    nu = X - m  # N x D
    # S + Λa (E x D x D) and G = P^½ S P^½ + I (P x D x D): one inverse, one determinant
    both = np.concatenate([S + pre.ls2[:, :, None] * pre.eye, pre.spsp * S + pre.eye])
    inv, isd = np.linalg.inv(both), 1.0 / np.sqrt(np.linalg.det(both))
    iSL, Gi, rdet = inv[:E], inv[E:], isd[E:]
    tL = nu @ iSL  # E x N x D: t_an = (S + Λa)⁻¹ ν_n
    e = np.exp(-0.5 * _sum(nu * tL, -1))  # E x N
    c = pre.c0 * isd[:E]
    w = c[:, None] * beta * e  # E x N
    M = _sum(w, -1)
    Ct = _sum(w[:, :, None] * tL, 1)  # E x D

    T = 0.5 * (pre.eye - Gi)
    U, Vv = nu * pre.al_a[:, None, :], nu * pre.al_b[:, None, :]  # P x N x D
    UT, VT = U @ T, Vv @ T
    nu2 = nu * nu
    left, right, vx = pre.left, pre.right, pre.vx
    left[:, :, :D] = 2.0 * UT
    left[:, :, D] = pre.ka0 - 0.5 * (pre.il_a @ nu2.T) + _sum(UT * U, -1)  # log k_a + uTu
    right[:, :D] = Vv.swapaxes(1, 2)  # right is P x (D+2) x N: rows [vᵀ, 1, log k_b + vTv]
    vx[:, :, :D] = Vv
    right[:, D + 1] = pre.kb0 - 0.5 * (pre.il_b @ nu2.T) + _sum(VT * Vv, -1)
    Q = np.matmul(left, right, out=pre.work)
    np.exp(Q, out=Q)
    R2 = Qta = None
    if pre.mean:  # (β_a β_bᵀ ⊙ Q) x = β_a ⊙ Q (β_b ⊙ x)
        R = Q @ (beta[b][:, :, None] * vx)
        Qb = R[:, :, D]  # Q β_b
        R = beta[a][:, :, None] * R
        if len(a) > E:  # pairs a < b: (β_a β_bᵀ ⊙ Q)ᵀ [u, 1], and Qᵀ β_a
            ux = pre.ux
            ux[:, :, :D] = U[E:]
            R2 = Q[E:].swapaxes(1, 2) @ (beta[a[E:]][:, :, None] * ux)
            Qta = R2[:, :, D]
            R2 = beta[b[E:]][:, :, None] * R2
    else:
        Qb = None
        WQ = np.multiply(Q, pre.W_np, out=Q)
        R = WQ @ vx
        if len(a) > E:  # pairs a < b: (W ⊙ Q)ᵀ [u, 1]
            ux = pre.ux
            ux[:, :, :D] = U[E:]
            R2 = WQ[E:].swapaxes(1, 2) @ ux
    GV0, rs = R[:, :, :D], R[:, :, D]  # Σ_k (W ⊙ Q)_nk v_k, row sums
    ssum = _sum(rs, 1)
    V = (pre.scatter @ (rdet * ssum + pre.offset)).reshape(E, E) - M[:, None] * M[None, :]
    cache = (pre, S, nu, nu2, beta, iSL, tL, e, c, w, M, Ct, Gi, rdet, T, U, Vv, GV0, rs,
             ssum, R2, Qb, Qta)  # fmt: skip
    return M, V, Ct.T, cache


def se_moments_backward(cache, gM, gV, gC, params: bool = True):
    """Vector-Jacobian product of :func:`se_moments_forward` (closed form).

    Returns:
        ``(gm, gS, gX, gbeta, gls)``, ``gS`` symmetrised; the last three ``None`` unless
        ``params`` (a mean-of-GP only: a full GP's ``W`` holds ``K⁻¹``, a constant here).
    """
    (pre, S, nu, nu2, beta, iSL, tL, e, c, w, M, Ct, Gi, rdet, T, U, Vv, GV0, rs,
     ssum, R2, Qb, Qta) = cache  # fmt: skip
    a, b = pre.a, pre.b
    E, D = pre.ls.shape
    sp, al_a, al_b = pre.sp, pre.al_a, pre.al_b
    # V = scatter(second + offset) − M Mᵀ: the pair adjoints and the means' share.
    gs = (pre.scatter.T @ gV.reshape(-1)) * rdet  # P: (gV_aa or gV_ab + gV_ba) |G|^-½
    gM = gM - (gV + gV.T) @ M

    # second_p = |G|^-½ Σ_nk W_nk Q_nk, log Q_nk = ka_n + kb_k + (u_n + v_k)ᵀ T (u_n + v_k),
    # u = ν ⊙ Λa⁻¹ P^-½, v = ν ⊙ Λb⁻¹ P^-½ (rows of U, Vv), T = ½ (I − G⁻¹). With
    # Gm = gs W ⊙ Q (the adjoint of log Q): r, cc its row and column sums, GV = Gm v,
    # GtU = Gmᵀ u; for a = b, Gm is symmetric and u = v: GtU = GV, cc = r.
    g3 = gs[:, None, None]
    GV, r = g3 * GV0, gs[:, None] * rs
    GtU, cc = GV.copy(), r.copy()
    if R2 is not None:  # pairs a < b: (W ⊙ Q)ᵀ [u, 1], from the forward pass
        GtU[E:], cc[E:] = g3[E:] * R2[:, :, :D], gs[E:, None] * R2[:, :, D]
    rU, cV = r[:, :, None] * U, cc[:, :, None] * Vv
    gU = 2.0 * (rU + GV) @ T
    gVv = 2.0 * (cV + GtU) @ T
    Ut, Vt = U.swapaxes(1, 2), Vv.swapaxes(1, 2)
    UGV = Ut @ GV
    gT = Ut @ rU + Vt @ cV + UGV + UGV.swapaxes(1, 2)
    # T = ½ (I − G⁻¹): dT = ½ G⁻¹ dG G⁻¹; |G|^-½: −½ |G|^-½ G⁻¹; G = P^½ S P^½ + I
    gG = 0.5 * Gi @ gT @ Gi - 0.5 * (gs * ssum)[:, None, None] * Gi
    gS = _sum(pre.spsp * gG, 0)
    gnu = _sum(al_a[:, None, :] * gU + al_b[:, None, :] * gVv, 0)
    gnu -= (r.T @ pre.il_a + cc.T @ pre.il_b) * nu

    # M_a = Σ_n w_an, C_a = Σ_n w_an t_an; w_an = c_a β_an e_an, c_a = σf² Π ℓ |S + Λa|^-½,
    # e_an = exp(−½ ν_nᵀ t_an), t_an = (S + Λa)⁻¹ ν_n.
    gCt = gC.T  # E x D
    h = gM[:, None] + (tL @ gCt[:, :, None])[:, :, 0]  # E x N
    wh = w * h
    phi = _sum(wh, -1)
    iSLgC = (iSL @ gCt[:, :, None])[:, :, 0]  # E x D
    gnu += _sum(w[:, :, None] * iSLgC[:, None, :] - wh[:, :, None] * tL, 0)
    gSL = _sym(
        -0.5 * phi[:, None, None] * iSL
        + 0.5 * tL.swapaxes(1, 2) @ (wh[:, :, None] * tL)
        - iSLgC[:, :, None] * Ct[:, None, :]
    )
    gS = _sym(gS + _sum(gSL, 0))
    gm = -_sum(gnu, 0)
    if not params:
        return gm, gS, None, None, None
    if not pre.mean:
        raise ModelError("gradients with respect to a full GP's data are not implemented")
    ls, iell2 = pre.ls, pre.iell2
    g_ala, g_alb = _sum(nu * gU, 1), _sum(nu * gVv, 1)  # P x D
    g_sp = _sum(2.0 * (gG * S) * sp[:, None, :], 2) - (g_ala * al_a + g_alb * al_b) / sp
    g_il = np.zeros_like(iell2)
    np.add.at(g_il, a, -0.5 * (r @ nu2) + g_ala / sp + g_sp / (2.0 * sp))
    np.add.at(g_il, b, -0.5 * (cc @ nu2) + g_alb / sp + g_sp / (2.0 * sp))
    gls = 2.0 * ls * np.diagonal(gSL, axis1=-2, axis2=-1) + phi[:, None] / ls
    gls = gls - 2.0 * g_il * iell2 / ls
    # W = β_a β_bᵀ: ∂/∂β_a = gs Q β_b, ∂/∂β_b = gs Qᵀ β_a (twice for a = b, Q symmetric)
    gbeta = c[:, None] * e * h
    np.add.at(gbeta, a[:E], 2.0 * gs[:E, None] * Qb[:E])
    if Qta is not None:
        np.add.at(gbeta, a[E:], gs[E:, None] * Qb[E:])
        np.add.at(gbeta, b[E:], gs[E:, None] * Qta)
    return gm, gS, gnu, gbeta, gls


def _np(x: torch.Tensor) -> np.ndarray:
    return x.detach().numpy()


class _GPMoments(torch.autograd.Function):
    """:func:`gp_moments` as one autograd node: :func:`se_moments_forward` and its
    closed-form gradient :func:`se_moments_backward` (checked against autograd of the plain
    formulas and by ``gradcheck`` in ``tests/test_pilco.py``). Autograd through the ~60 small
    operations of the moments costs more than their arithmetic. Gradients reach ``m``,
    ``S`` (symmetrised: callers pass symmetric matrices) and, for a mean-of-GP (a policy),
    its inputs, weights ``beta`` and lengthscales ``ls`` (the values are ``pre``'s, taken from
    the same posterior); not the signal variances.
    """

    @staticmethod
    def forward(ctx, m, S, X, beta, ls, pre: Prepared):  # noqa: D102 (see the class)
        M, V, C, ctx.cache = se_moments_forward(_np(m), _np(S), _np(X), _np(beta), pre)
        return torch.from_numpy(M), torch.from_numpy(V), torch.from_numpy(np.ascontiguousarray(C))

    @staticmethod
    def backward(ctx, gM, gV, gC):  # noqa: D102
        params = any(ctx.needs_input_grad[2:5])
        out = se_moments_backward(ctx.cache, _np(gM), _np(gV), _np(gC), params)
        return (*(None if x is None else torch.from_numpy(x) for x in out), None)


def gp_moments(
    post: SEPosterior, m: torch.Tensor, S: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Moments of ``E`` SE-kernel GPs at a Gaussian input ``z ~ N(m, S)``.

    With ``ν_n = z_n − m``, ``Λ_a = diag(ℓ_a²)``, ``β_a = (K_a + σn_a² I)⁻¹ y_a``:

    * mean ``μ_a = Σ_n β_an q_an``, ``q_an = σf_a² |Λ_a|^½ |S + Λ_a|^(−½)
      exp(−½ ν_nᵀ (S + Λ_a)⁻¹ ν_n)``;
    * ``C[:, a] = S⁻¹ cov(z, f_a) = Σ_n β_an q_an (S + Λ_a)⁻¹ ν_n``;
    * ``E[f_a f_b] = |R|^(−½) Σ_ij W_ij Q_ij (+ σf_a² if a = b)`` with
      ``R = S(Λ_a⁻¹ + Λ_b⁻¹) + I``, ``Q_ij = k_a(z_i, m) k_b(z_j, m) exp(½ ζ_ijᵀ R⁻¹ S ζ_ij)``,
      ``ζ_ij = Λ_a⁻¹ν_i + Λ_b⁻¹ν_j`` and ``W = β_a β_bᵀ − [a = b] K_a⁻¹``: for ``a = b`` a full GP
      (``post.K_inv`` given, pilco's ``gp0``) adds the expected latent variance
      ``σf_a² − |R|^(−½) tr(K_a⁻¹ Q)`` (the noise is excluded); a mean-of-GP (pilco's
      ``gp2``, the RBF policy) has no function uncertainty and adds
      :data:`POLICY_VAR_JITTER`, as ``gp2d.m`` does.

    Computed stably as ``|R| = |G|``, ``½ R⁻¹S = ½ P^(−½) (I − G⁻¹) P^(−½)`` with
    ``P = Λ_a⁻¹ + Λ_b⁻¹`` and ``G = P^½ S P^½ + I`` (symmetric, eigenvalues ≥ 1 for any
    positive semi-definite ``S``, so a singular joint state–action covariance is harmless).
    The ``P x N x N`` matrices ``Q`` are one batched product and one ``exp``; the gradient is
    in closed form (:class:`_GPMoments`).

    Args:
        post: the GP; ``post.inputs`` is ``N x D``.
        m: ``D`` input mean.
        S: ``D x D`` input covariance (symmetric).

    Returns:
        ``(M, V, C)``: ``E`` mean, ``E x E`` covariance, ``D x E`` ``S⁻¹ cov(z, f)``.
    """
    return _GPMoments.apply(m, S, post.inputs, post.beta, post.lengthscales, post.pre)
