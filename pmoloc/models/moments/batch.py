"""Moments of an SE-kernel GP at ``B`` Gaussian inputs at once, forward only
(:func:`se_moments_batch`; the receding-horizon controller's sequences take one step of
moment matching together)."""

from __future__ import annotations

import numpy as np
import torch

from pmoloc.models.moments.posterior import Prepared

_sum = np.add.reduce  # ndarray.sum without its Python wrapper (many small calls here)


BATCH_ELEMENTS = (
    1 << 18
)  #: ``Q`` entries one chunk of :func:`se_moments_batch` holds (2 MB: cache-resident)


def inv_det(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverses and determinants of stacked ``D x D`` matrices; for ``D = 3`` by cofactors on
    contiguous rows (a few dozen vectorised products instead of LAPACK per matrix)."""
    if A.shape[-1] != 3:
        return np.linalg.inv(A), np.linalg.det(A)
    a, b, c, d, e, f, g, h, i = np.ascontiguousarray(A.reshape(-1, 9).T)
    co = np.empty((9, len(a)))
    np.subtract(e * i, f * h, out=co[0]), np.subtract(c * h, b * i, out=co[1])
    np.subtract(b * f, c * e, out=co[2]), np.subtract(f * g, d * i, out=co[3])
    np.subtract(a * i, c * g, out=co[4]), np.subtract(c * d, a * f, out=co[5])
    np.subtract(d * h, e * g, out=co[6]), np.subtract(b * g, a * h, out=co[7])
    np.subtract(a * e, b * d, out=co[8])
    det = a * co[0] + b * co[3] + c * co[6]
    co /= det
    return co.T.reshape(A.shape), det.reshape(A.shape[:-2])


def se_moments_batch(m: np.ndarray, S: np.ndarray, X: np.ndarray, beta: np.ndarray, pre: Prepared):
    """The moments of :func:`se_moments_forward` for ``B`` Gaussian inputs at once, forward
    only (no gradient): the receding-horizon controller's ``B`` sequences take one step of
    moment matching together (:mod:`pmoloc.controllers.mpc`).

    The same quantities (``tests/test_mpc.py`` holds the two equal to rounding), arranged for
    few operations whatever ``B``: every exponent is a quadratic form in ``ν_n = x_n − m``,
    so all of them are one product of a small coefficient array with ``ν ⊗ ν``; then ``Q``
    is one batched product, one ``exp`` and one batched product with ``W``, in chunks of at
    most :data:`BATCH_ELEMENTS` entries. With ``T = ½ (I − G⁻¹)`` and
    ``αa = Λa⁻¹ (Λa⁻¹ + Λb⁻¹)^-½``:

        log Q_ij = log σf_a² σf_b² + ν_iᵀ Ba ν_i + ν_jᵀ Bb ν_j + 2 ν_iᵀ A ν_j,
        A = diag(αa) T diag(αb),   Ba = diag(αa) T diag(αa) − ½ Λa⁻¹,   Bb likewise.

    Args:
        m: ``B x D`` means; S: ``B x D x D`` symmetric covariances; X, beta, pre: as
            :func:`se_moments_forward`.

    Returns:
        ``(M, V, C)``: ``B x E``, ``B x E x E``, ``B x D x E``.
    """
    E, D = pre.ls.shape
    B, N, P = len(m), len(X), len(pre.a)
    nuT = np.subtract(X.T[:, None], m.T[:, :, None], order="C")  # D x B x N: long inner loops
    nn = (nuT[:, None] * nuT[None]).reshape(D * D, B, N).swapaxes(0, 1)  # B x D² x N: ν ⊗ ν
    Sb = S[:, None]
    both = np.concatenate([Sb + pre.ls2[:, :, None] * pre.eye, pre.spsp * Sb + pre.eye], 1)
    inv, det = inv_det(both)  # B x (E+P) x D x D
    isd = 1.0 / np.sqrt(det)
    iSL = inv[:, :E]  # (S + Λa)⁻¹
    T = 0.5 * (pre.eye - inv[:, E:])  # B x P x D x D
    A, Ba, Bb = T * pre.outer3 + pre.diag3
    forms = np.concatenate([-0.5 * iSL, Ba, Bb], 1).reshape(B, E + 2 * P, D * D)
    quad = forms @ nn  # B x (E + 2P) x N: every quadratic form, one product
    w = (pre.c0 * isd[:, :E])[:, :, None] * beta * np.exp(quad[:, :E])  # B x E x N
    M = _sum(w, -1)  # B x E
    nuB = nuT.swapaxes(0, 1)  # B x D x N
    C = ((nuB @ w.swapaxes(1, 2)).swapaxes(1, 2)[:, :, None] @ iSL)[:, :, 0].swapaxes(1, 2)

    left = np.empty((B, P, D + 2, N))  # rows [2 Aᵀ ν, la, 1]: Σ_r left_ri right_rj = log Q_ij
    right = np.empty((B, P, D + 2, N))  # rows [ν, 1, lb]
    left[:, :, :D] = (2.0 * A).swapaxes(-1, -2) @ nuB[:, None]
    left[:, :, D] = quad[:, E : E + P] + pre.ka0
    left[:, :, D + 1] = right[:, :, D] = 1.0
    right[:, :, :D] = nuB[:, None]
    right[:, :, D + 1] = quad[:, E + P :] + pre.kb0
    ssum = np.empty((B, P))
    step = max(1, BATCH_ELEMENTS // (P * N * N))
    for k in range(0, B, step):
        part = slice(k, k + step)
        Q = torch.from_numpy(left[part].swapaxes(-1, -2) @ right[part]).exp_()  # b x P x N x N
        if pre.mean:  # β_aᵀ Q β_b
            Qb = (Q.numpy() @ beta[pre.b][:, :, None])[..., 0]
            ssum[part] = _sum(beta[pre.a] * Qb, -1)
        else:  # Σ_ij W_ij Q_ij of every pair: one batched product
            ssum[part] = (Q.numpy().reshape(-1, P, N * N).swapaxes(0, 1) @ pre.W_flat)[..., 0].T
    pairs = isd[:, E:] * ssum + pre.offset  # B x P
    V = (pairs @ pre.scatter.T).reshape(B, E, E) - M[:, :, None] * M[:, None, :]
    return M, V, C
