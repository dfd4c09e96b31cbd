"""Moment matching for PILCO (Deisenroth's thesis / TPAMI 2015; pilco-matlab V0.9), in torch.

Every function maps a Gaussian input ``N(m, S)`` to the exact first two moments of an output
plus ``C = S⁻¹ cov(input, output)``, the "inv(s) times input-output covariance" of
pilco-matlab, which is how cross-covariances are chained through :func:`propagate`. Float64,
differentiable by autograd (the policy parameters get their gradients this way instead of
pilco's hand-written ``*d.m`` derivatives).

Vocabulary as in :mod:`pmoloc.types`: ``N`` training points, ``D`` input dimensions, ``E``
outputs, ``nx`` states, ``nu`` controls. All quantities are in the normalised units of
:class:`pmoloc.models.gp.GPDynamicsModel`.

========================  ======================  ======================================
function                  pilco-matlab            what
========================  ======================  ======================================
:func:`gp_moments`        ``gp0`` / ``gp2``       SE-kernel GP at a Gaussian input
:func:`se_moments_batch`  ``gp0`` / ``gp1``       the same for ``B`` inputs at once, forward
                                                  only (the receding-horizon controller;
                                                  ``gp1``: a FITC posterior,
                                                  :mod:`pmoloc.models.fitc`)
:func:`sin_moments`       ``gSin``                ``e · sin(z)``
:func:`sat_moments`       ``gSat``                ``(9 sin z + sin 3z) / 8``
:class:`RBFPolicy`        ``congp``               the RBF network's parameters
:func:`squashed_moments`  ``conCat(congp, ·)``    RBF network, then squashing
:func:`policy_moments`    (mapping)               the same in the control box ``[0, 1]``
:func:`propagate`         ``propagate``           one step of the joint state–action law
:func:`saturating_cost`   ``lossSat``             expected saturating cost (angle only)
========================  ======================  ======================================
"""

from __future__ import annotations

import contextlib
import functools
import math
from dataclasses import dataclass

import numpy as np
import torch

from pmoloc import seeding
from pmoloc.errors import ModelError

_DT = torch.float64
POLICY_VAR_JITTER = 1e-6  #: added to the RBF network's output variance, as pilco's gp2d does
POLICY_NOISE_VAR = 1e-4  #: the RBF network's fixed noise variance (pilco's congp: sd 0.01)


@dataclass(frozen=True)
class SEPosterior:
    """A fitted SE-ARD GP with ``E`` outputs, as moment matching needs it.

    Attributes:
        inputs: ``N x D`` training inputs (the RBF centres for a policy).
        beta: ``E x N`` weights ``(K + σn² I)⁻¹ y``.
        lengthscales: ``E x D``.
        signal_var: ``E`` signal variances ``σf²``.
        K_inv: ``E x N x N`` ``(K + σn² I)⁻¹``; ``None`` for a mean-of-GP (RBF network), whose
            prediction has no function uncertainty (pilco's ``gp2``).
        noise_var: ``E`` learned noise variances (used only by the policy's noisy input).
    """

    inputs: torch.Tensor
    beta: torch.Tensor
    lengthscales: torch.Tensor
    signal_var: torch.Tensor
    K_inv: torch.Tensor | None = None
    noise_var: torch.Tensor | None = None

    @staticmethod
    def from_model(model) -> SEPosterior:
        """The cached posterior of a fitted :class:`~pmoloc.models.gp.GPDynamicsModel`."""
        return SEPosterior(
            inputs=model.train_inputs,
            beta=model.alpha,
            lengthscales=model.lengthscales,
            signal_var=model.signal_var,
            K_inv=model.K_inv,
            noise_var=model.noise_var,
        )

    @functools.cached_property
    def pre(self) -> _Prepared:
        """Quantities that do not depend on the test input, computed once per posterior."""
        return _Prepared.of(self)


MIN_VAR = 1e-12  #: the floor of a propagated state variance (:func:`symmetrise`)


def symmetrise(S: torch.Tensor, min_var: float = MIN_VAR) -> torch.Tensor:
    """``(S + Sᵀ)/2`` with the diagonal clamped below at ``min_var`` (differentiably)."""
    S = 0.5 * (S + S.transpose(-1, -2))
    d = S.diagonal(dim1=-2, dim2=-1)
    return S + torch.diag_embed(torch.relu(min_var - d))


@dataclass(frozen=True)
class _Prepared:
    """What the moments of one posterior need that does not depend on the test input, for
    the ``P = E(E+1)/2`` output pairs ``(a, b)``, ordered ``(0,0) … (E−1,E−1)`` then
    ``a < b`` (numpy arrays; ``W`` a torch tensor).

    A full GP carries ``W = β_a β_bᵀ − [a = b] K_a⁻¹`` (a constant); a mean-of-GP
    (``W is None``) has the rank-one ``W = β_a β_bᵀ``, never formed: ``W ⊙ Q`` products are
    ``β_a ⊙ Q (β_b ⊙ ·)``, and the gradient reaches ``β`` through them.
    """

    a: np.ndarray  # P
    b: np.ndarray  # P
    ls: np.ndarray  # E x D lengthscales
    ls2: np.ndarray  # E x D, Λ diagonals
    iell2: np.ndarray  # E x D, Λ⁻¹ diagonals
    il_a: np.ndarray  # P x D, Λa⁻¹ per pair
    il_b: np.ndarray  # P x D
    sp: np.ndarray  # P x D, (Λa⁻¹ + Λb⁻¹)^½
    spsp: np.ndarray  # P x D x D, sp sp ᵀ
    al_a: np.ndarray  # P x D, Λa⁻¹ (Λa⁻¹ + Λb⁻¹)^-½
    al_b: np.ndarray  # P x D
    c0: np.ndarray  # E, σf² Π ℓ
    ka0: np.ndarray  # P x 1, log σf_a²
    kb0: np.ndarray  # P x 1, log σf_b²
    eye: np.ndarray  # D x D
    W: torch.Tensor | None  # P x N x N (full GP), None (mean-of-GP)
    offset: np.ndarray  # P, σf_a² (full GP) or POLICY_VAR_JITTER (mean-of-GP) where a = b
    scatter: np.ndarray  # E² x P, pair values -> symmetric E x E
    left: np.ndarray  # P x N x (D+2) work arrays of the exponent's factors
    right: np.ndarray
    vx: np.ndarray  # P x N x (D+1): [v, 1]
    ux: np.ndarray  # P x N x (D+1): [u, 1]

    @property
    def mean(self) -> bool:
        return self.W is None

    @functools.cached_property
    def outer3(self) -> np.ndarray:
        """``3 x 1 x P x D x D``: ``αa αbᵀ``, ``αa αaᵀ``, ``αb αbᵀ`` (:func:`se_moments_batch`)."""
        al_a, al_b = self.al_a[:, :, None], self.al_b[:, :, None]
        o = [al_a * al_b.swapaxes(1, 2), al_a * al_a.swapaxes(1, 2), al_b * al_b.swapaxes(1, 2)]
        return np.stack(o)[:, None]

    @functools.cached_property
    def diag3(self) -> np.ndarray:
        """``3 x 1 x P x D x D``: ``0``, ``−½ Λa⁻¹``, ``−½ Λb⁻¹``."""
        d = [np.zeros_like(self.spsp), -0.5 * self.il_a[:, :, None] * self.eye,
             -0.5 * self.il_b[:, :, None] * self.eye]  # fmt: skip
        return np.stack(d)[:, None]

    @functools.cached_property
    def W_flat(self) -> np.ndarray:
        """``P x N² x 1``: ``W`` flattened per pair (:func:`se_moments_batch`)."""
        return self.W.numpy().reshape(len(self.a), -1, 1)

    @staticmethod
    def of(post: SEPosterior) -> _Prepared:
        E, D = post.lengthscales.shape
        N = post.inputs.shape[0]
        off = np.triu_indices(E, 1)
        a = np.concatenate([np.arange(E), off[0]])
        b = np.concatenate([np.arange(E), off[1]])
        P = len(a)
        sf2 = post.signal_var.detach().numpy().astype(float)
        W = None
        if post.K_inv is not None:
            beta, ta, tb = post.beta.detach(), torch.from_numpy(a), torch.from_numpy(b)
            W = beta[ta][:, :, None] * beta[tb][:, None, :]
            W = torch.cat([W[:E] - post.K_inv.detach(), W[E:]]).contiguous()
            diag = sf2
        else:
            diag = np.full(E, POLICY_VAR_JITTER)
        scatter = np.zeros((E * E, P))
        scatter[a * E + b, np.arange(P)] = 1.0
        scatter[b * E + a, np.arange(P)] = 1.0
        ls = np.array(post.lengthscales.detach().numpy(), dtype=float)
        ls2 = ls * ls
        iell2 = 1.0 / ls2
        il_a, il_b = iell2[a], iell2[b]
        sp = np.sqrt(il_a + il_b)
        log_sf2 = np.log(sf2)
        left, right = np.ones((P, N, D + 2)), np.ones((P, N, D + 2))
        return _Prepared(
            a=a, b=b, ls=ls, ls2=ls2, iell2=iell2, il_a=il_a, il_b=il_b, sp=sp,
            spsp=sp[:, :, None] * sp[:, None, :], al_a=il_a / sp, al_b=il_b / sp,
            c0=sf2 * np.prod(ls, -1), ka0=log_sf2[a][:, None], kb0=log_sf2[b][:, None],
            eye=np.eye(D), W=W, offset=np.concatenate([diag, np.zeros(P - E)]),
            scatter=scatter, left=left, right=right,
            vx=np.ones((P, N, D + 1)), ux=np.ones((P - E, N, D + 1)),
        )  # fmt: skip


_sum = np.add.reduce  # ndarray.sum without its Python wrapper (many small calls here)


def _sym(A: np.ndarray) -> np.ndarray:
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def _bmm(A, B) -> np.ndarray:
    """Batched product, in torch (several times numpy's speed for these shapes)."""
    A = A if torch.is_tensor(A) else torch.from_numpy(A)
    return torch.bmm(A, B if torch.is_tensor(B) else torch.from_numpy(B)).numpy()


def se_moments_forward(m, S, X, beta, pre: _Prepared, work=None, keep_into=None):
    """The moments of :func:`gp_moments` in numpy (the ``N x N`` work in torch), and what
    :func:`se_moments_backward` needs.

    The ``N x N`` work is three passes for every pair: the exponent (one batched product),
    its ``exp``, and one product ``(W ⊙ Q) [v, 1]`` that gives the second moment and,
    saved, the gradient's ``Σ_k (W ⊙ Q)_nk v_k``; for the pairs ``a = b`` the matrix is
    symmetric and the gradient needs no further pass.

    Args:
        m: ``D`` mean, S: ``D x D`` symmetric covariance of the input; X: ``N x D`` inputs;
        beta: ``E x N``; pre: ``_Prepared.of`` the posterior (its lengthscales);
        work: an optional ``P x N x N`` float64 tensor for ``Q`` (reused storage: a fresh
        multi-megabyte array per call costs page faults); keep_into: an optional
        ``(P − E) x N x N`` tensor that receives what the gradient needs (else a view of
        ``work``: valid until it is reused).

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
    right[:, :, :D] = vx[:, :, :D] = Vv
    right[:, :, D + 1] = pre.kb0 - 0.5 * (pre.il_b @ nu2.T) + _sum(VT * Vv, -1)
    tl, tr = torch.from_numpy(left), torch.from_numpy(right).transpose(1, 2)
    if keep_into is not None and len(a) > E and not pre.mean:
        # the pairs a < b straight into the caller's storage (no copy of an N x N matrix)
        Qs = (torch.bmm(tl[:E], tr[:E], out=None if work is None else work[:E]),
              torch.bmm(tl[E:], tr[E:], out=keep_into))  # fmt: skip
    else:
        Qs = (torch.bmm(tl, tr, out=work),)
    for q in Qs:
        q.exp_()
    Q = Qs[0]
    if pre.mean:  # (β_a β_bᵀ ⊙ Q) x = β_a ⊙ Q (β_b ⊙ x)
        R = _bmm(Q, beta[b][:, :, None] * vx)
        Qb = R[:, :, D]  # Q β_b
        R = beta[a][:, :, None] * R
        keep = Q[E:] if keep_into is None else keep_into.copy_(Q[E:])
    else:
        Qb = None
        if len(Qs) == 2:
            Qs[0].mul_(pre.W[:E])
            keep = Qs[1].mul_(pre.W[E:])
            R = np.concatenate([_bmm(Qs[0], vx[:E]), _bmm(keep, vx[E:])])
        else:
            WQ = Q.mul_(pre.W)
            R = _bmm(WQ, vx)
            keep = WQ[E:] if keep_into is None else keep_into.copy_(WQ[E:])
    GV0, rs = R[:, :, :D], R[:, :, D]  # Σ_k (W ⊙ Q)_nk v_k, row sums
    ssum = _sum(rs, 1)
    V = (pre.scatter @ (rdet * ssum + pre.offset)).reshape(E, E) - M[:, None] * M[None, :]
    cache = (pre, S, nu, nu2, beta, iSL, tL, e, c, w, M, Ct, Gi, rdet, T, U, Vv, GV0, rs,
             ssum, keep, Qb)  # fmt: skip
    return M, V, Ct.T, cache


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


def se_moments_batch(m: np.ndarray, S: np.ndarray, X: np.ndarray, beta: np.ndarray, pre: _Prepared):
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


def se_moments_backward(cache, gM, gV, gC, params: bool = True):
    """Vector-Jacobian product of :func:`se_moments_forward` (closed form).

    Returns:
        ``(gm, gS, gX, gbeta, gls)``, ``gS`` symmetrised; the last three ``None`` unless
        ``params`` (a mean-of-GP only: a full GP's ``W`` holds ``K⁻¹``, a constant here).
    """
    (pre, S, nu, nu2, beta, iSL, tL, e, c, w, M, Ct, Gi, rdet, T, U, Vv, GV0, rs,
     ssum, keep, Qb) = cache  # fmt: skip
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
    Qta = None
    if len(a) > E:  # pairs a < b: one more pass, (W ⊙ Q)ᵀ [u, 1]
        ux = pre.ux
        ux[:, :, :D] = U[E:]
        if pre.mean:
            R2 = _bmm(keep.transpose(1, 2), beta[a[E:]][:, :, None] * ux)
            Qta = R2[:, :, D]  # Qᵀ β_a
            R2 = beta[b[E:]][:, :, None] * R2
        else:
            R2 = _bmm(keep.transpose(1, 2), ux)
        GtU[E:], cc[E:] = g3[E:] * R2[:, :, :D], gs[E:, None] * R2[:, :, D]
    rU, cV = r[:, :, None] * U, cc[:, :, None] * Vv
    gU = 2.0 * (rU + GV) @ T
    gVv = 2.0 * (cV + GtU) @ T
    Ut, Vt = np.swapaxes(U, 1, 2), np.swapaxes(Vv, 1, 2)
    UGV = Ut @ GV
    gT = Ut @ rU + Vt @ cV + UGV + np.swapaxes(UGV, 1, 2)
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
    gSL = _sym(-0.5 * phi[:, None, None] * iSL + 0.5 * np.swapaxes(tL, 1, 2) @ (wh[:, :, None] * tL)
               - iSLgC[:, :, None] * Ct[:, None, :])  # fmt: skip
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
    def forward(ctx, m, S, X, beta, ls, pre: _Prepared):  # noqa: D102 (see the class)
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


def _exp_expm1(lam: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``e^λ expm1(x)`` without overflow: ``e^(λ + x⁺) (expm1(x⁻) − expm1(−x⁺))`` with
    ``x⁺ = max(x, 0)``, ``x⁻ = x − x⁺``; finite whenever ``λ + x⁺`` is (in the squashings
    ``λ ± V_ij ≤ 0`` for any covariance), accurate for tiny ``x`` (no ``e^(λ+x) − e^λ``
    cancellation), and with the right derivative at ``x = 0``."""
    xp = torch.relu(x)
    return torch.exp(lam + xp) * (torch.expm1(x - xp) - torch.expm1(-xp))


def sin_moments(
    m: torch.Tensor, V: torch.Tensor, e: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Moments of ``y = e ⊙ sin(z)``, ``z ~ N(m, V)`` (pilco's ``gSin``; ``K``-vectors).

    ``E[y_i] = e_i exp(−V_ii/2) sin m_i``;
    ``cov(y_i, y_j) = e_i e_j / 2 [(e^{λ_ij + V_ij} − e^{λ_ij}) cos(m_i − m_j)
    − (e^{λ_ij − V_ij} − e^{λ_ij}) cos(m_i + m_j)]``, ``λ_ij = −(V_ii + V_jj)/2``;
    ``V⁻¹ cov(z, y) = diag(e exp(−V_ii/2) cos m)`` (exact for any Gaussian ``z``).
    The differences ``e^{λ ± V} − e^{λ}`` are :func:`_exp_expm1` (finite and accurate for
    any variance, tiny or huge).

    Returns:
        ``(M, S, C)``: ``K`` mean, ``K x K`` covariance, ``K x K`` ``V⁻¹ cov(z, y)``.
    """
    v = V.diagonal()
    M = e * torch.exp(-v / 2) * torch.sin(m)
    lam = -(v[:, None] + v[None, :]) / 2
    S = _exp_expm1(lam, V) * torch.cos(m[:, None] - m[None, :]) - _exp_expm1(lam, -V) * torch.cos(
        m[:, None] + m[None, :]
    )
    S = (e[:, None] * e[None, :] / 2) * S
    C = torch.diag(e * torch.exp(-v / 2) * torch.cos(m))
    return M, S, C


@functools.lru_cache(maxsize=8)
def _sat_constants(K: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    eye = torch.eye(K, dtype=_DT)
    P = torch.cat([eye, 3.0 * eye])  # 2K x K: z -> [z, 3z]
    amp = torch.cat([9.0 * torch.ones(K, dtype=_DT), torch.ones(K, dtype=_DT)]) / 8.0
    return P, amp, torch.cat([eye, eye], 1)  # the last sums the halves


def sat_moments(
    m: torch.Tensor, V: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Moments of the squashing ``y = (9 sin z + sin 3z)/8`` (pilco's ``gSat``), ``z ~ N(m, V)``.

    As pilco-matlab: augment ``z`` to ``[z, 3z]`` (a degenerate Gaussian), apply
    :func:`sin_moments` with amplitudes ``[9/8, 1/8]`` and sum the two halves.

    Returns:
        ``(M, S, C)``: ``K`` mean, ``K x K`` covariance, ``K x K`` ``V⁻¹ cov(z, y)``.
    """
    P, amp, Ps = _sat_constants(m.shape[0])
    M2, S2, C2 = sin_moments(P @ m, P @ V @ P.T, amp)
    return Ps @ M2, symmetrise(Ps @ S2 @ Ps.T, 0.0), P.T @ C2 @ Ps.T


SQUASHES = {"gsat": sat_moments, "gsin": lambda m, V: sin_moments(m, V, torch.ones_like(m))}


def squash_point(z: torch.Tensor, squash: str) -> torch.Tensor:
    """The squashing function itself (deterministic input), in ``[−1, 1]``."""
    return (9.0 * torch.sin(z) + torch.sin(3.0 * z)) / 8.0 if squash == "gsat" else torch.sin(z)


def squashed_moments(
    policy: SEPosterior, m: torch.Tensor, S: torch.Tensor, squash: str = "gsat"
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """RBF-network policy followed by squashing into ``[−1, 1]`` (pilco's
    ``conCat(@congp, @gSat)`` with ``maxU = 1``). ``S⁻¹ cov(x, y) = C_π C_squash``
    (``cov(x, y) = cov(x, z) V_z⁻¹ cov(z, y)`` for a Gaussian ``(x, z)``, as ``conCat``
    chains it).

    Returns:
        ``(M, V, C)``: ``nu`` mean, ``nu x nu`` covariance, ``nx x nu`` ``S⁻¹ cov(x, y)``.
    """
    Mz, Vz, Cz = gp_moments(policy, m, S)
    Ms, Vs, Cs = SQUASHES[squash](Mz, Vz)
    return Ms, Vs, Cz @ Cs


def policy_moments(
    policy: SEPosterior, m: torch.Tensor, S: torch.Tensor, squash: str = "gsat"
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The normalised control ``u = ½ + ½ y`` in ``[0, 1]`` of :func:`squashed_moments`
    (the symmetric ``maxU`` mapped to ``[u_min, u_max]``).

    Returns:
        ``(M, V, C)``: ``nu`` mean, ``nu x nu`` covariance, ``nx x nu`` ``S⁻¹ cov(x, u)``.
    """
    Ms, Vs, Cs = squashed_moments(policy, m, S, squash)
    return 0.5 + 0.5 * Ms, 0.25 * Vs, 0.5 * Cs


@contextlib.contextmanager
def _one_thread():
    """Run the block on one torch thread, then restore the setting."""
    before = torch.get_num_threads()
    if before != 1:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


def _weights(K: torch.Tensor, targets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    L, info = torch.linalg.cholesky_ex(K)
    return torch.cholesky_solve(targets, L), info


class _OneThreadWeights(torch.autograd.Function):
    """The policy's weights ``K⁻¹ y`` and their gradient on one torch thread, whatever the
    search's thread count: MKL's multi-threaded triangular solves (in the Cholesky solve's
    backward) split their right-hand sides by thread and round differently, which made the
    search's result depend on the thread count. Autograd's own formulas, run inside."""

    @staticmethod
    def forward(ctx, K, targets):  # noqa: D102
        with _one_thread(), torch.enable_grad():
            Kd, td = K.detach().requires_grad_(), targets.detach().requires_grad_()
            beta, info = _weights(Kd, td)
        ctx.graph = (Kd, td, beta)
        ctx.mark_non_differentiable(info)
        return beta.detach(), info

    @staticmethod
    def backward(ctx, g_beta, _g_info):  # noqa: D102
        Kd, td, beta = ctx.graph
        with _one_thread():
            gK, gt = torch.autograd.grad(beta, (Kd, td), g_beta)
        return gK, gt


class RBFPolicy:
    """The RBF network ``π(x) = k(x, c) (K + σn² I)⁻¹ y`` with all parameters in one vector.

    ``theta = [centres (num_basis x nx), targets (num_basis x nu), log lengthscales (nx)]``;
    the signal variance is 1 and ``σn² = POLICY_NOISE_VAR`` (fixed, pilco's ``congp``).
    """

    def __init__(self, num_basis: int, nx: int, nu: int = 1) -> None:
        self.num_basis, self.nx, self.nu = num_basis, nx, nu

    def initial(self, seed: int, lengthscale: float, centres: str = "sobol") -> torch.Tensor:
        """Centres spread over the normalised state box, targets ``0.1 · N(0, 1)`` (pilco's
        initialisation, seeded), lengthscales ``lengthscale``. The Sobol scramble and the
        targets come from ``seed``'s ``policy_centres`` and ``policy_targets`` streams
        (:mod:`pmoloc.seeding`): two torch generators that share no bits.

        ``centres="grid"``: a regular grid of ``k^nx = num_basis`` points over
        ``[0.05, 0.95]^nx`` in MATLAB's ``meshgrid``/``(:)`` order (pilco-matlab's runs on
        this problem, and the fixtures' ``grid`` policies); ``"sobol"``: a scrambled Sobol
        draw over ``[0, 1]^nx``. (Drawn from the tight initial-state Gaussian instead, the
        centres would make a singular Gram matrix.)
        """
        if centres == "grid":
            k = round(self.num_basis ** (1.0 / self.nx))
            if k**self.nx != self.num_basis:
                raise ModelError(
                    f"a grid of centres needs num_basis = k^{self.nx}, got {self.num_basis}"
                )
            axes = torch.meshgrid(*[torch.linspace(0.05, 0.95, k, dtype=_DT)] * self.nx,
                                  indexing="xy")  # fmt: skip
            points = torch.stack([g.T.reshape(-1) for g in axes], 1)  # MATLAB's g(:)
        else:
            seed_c = seeding.torch_seed(seed, "policy_centres")
            sobol = torch.quasirandom.SobolEngine(self.nx, scramble=True, seed=seed_c)
            points = sobol.draw(self.num_basis, dtype=_DT)
        gen = torch.Generator().manual_seed(seeding.torch_seed(seed, "policy_targets"))
        targets = 0.1 * torch.randn(self.num_basis, self.nu, generator=gen, dtype=_DT)
        log_ls = torch.full((self.nx,), math.log(lengthscale), dtype=_DT)
        return torch.cat([points.reshape(-1), targets.reshape(-1), log_ls])

    def unpack(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        n, nx, nu = self.num_basis, self.nx, self.nu
        return (
            theta[: n * nx].reshape(n, nx),
            theta[n * nx : n * (nx + nu)].reshape(n, nu),
            theta[n * (nx + nu) :],
        )

    def posterior(self, theta: torch.Tensor) -> SEPosterior:
        """The policy as a mean-of-GP (``K_inv=None``) for :func:`policy_moments`."""
        centres, targets, log_ls = self.unpack(theta)
        ls = torch.exp(log_ls).expand(self.nu, self.nx)
        A = centres / ls[0]
        d2 = ((A[:, None, :] - A[None, :, :]) ** 2).sum(-1)
        K = torch.exp(-0.5 * d2) + POLICY_NOISE_VAR * torch.eye(self.num_basis, dtype=_DT)
        if torch.is_grad_enabled() and (K.requires_grad or targets.requires_grad):
            beta, info = _OneThreadWeights.apply(K, targets)
        else:
            with _one_thread():
                beta, info = _weights(K, targets)
        if bool(info):  # cannot happen in exact arithmetic (σn² > 0); guard anyway
            raise ModelError("policy Gram matrix is not positive definite")
        return SEPosterior(centres, beta.T, ls, torch.ones(self.nu, dtype=_DT))  # nu x num_basis

    @staticmethod
    def mean(post: SEPosterior, x: torch.Tensor) -> torch.Tensor:
        """Pre-squash output at deterministic states ``M x nx`` -> ``M x nu``."""
        A, B = x / post.lengthscales[0], post.inputs / post.lengthscales[0]
        k = torch.exp(-0.5 * ((A[:, None, :] - B[None, :, :]) ** 2).sum(-1))
        return k @ post.beta.T


def propagate(
    m: torch.Tensor,
    S: torch.Tensor,
    policy: SEPosterior,
    dynamics: SEPosterior,
    squash: str = "gsat",
    input_noise: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One step of PILCO's state distribution (pilco-matlab ``propagate.m``).

    1. control ``u`` from the policy at the (noisy) state ``N(m, S + diag(input_noise))``;
       ``cov(x, u) = S C_u`` (the noise-free state covariance, as ``propagate.m``);
    2. the joint ``[x, u] ~ N([m; M_u], [[S, S C_u], [C_uᵀ S, V_u]])``;
    3. ``Δ`` from the dynamics GP at the joint; ``cov([x, u], Δ) = Σ_joint C_Δ``;
    4. ``x' = x + Δ``: ``m' = m + M_Δ``, ``S' = S + V_Δ + cov(x, Δ) + cov(x, Δ)ᵀ``.

    Args:
        m: ``nx`` state mean; S: ``nx x nx`` state covariance (normalised units).
        policy: the RBF network (a mean-of-GP on ``nx`` inputs).
        dynamics: the GP of ``Δx`` on ``[x, u]`` (``E = nx`` outputs, ``D = nx + nu``).
        squash: ``"gsat"`` or ``"gsin"``.
        input_noise: ``nx`` variances added to the policy's input covariance (V0.9's
            "noisy state measurement", half the learned noise variances), or ``None``.

    Returns:
        ``(m', S')``: the next state's mean and covariance.
    """
    nx = m.shape[0]
    Sp = S if input_noise is None else S + torch.diag(input_noise)
    Mu, Vu, Cu = policy_moments(policy, m, Sp, squash)
    q = S @ Cu  # nx x nu
    Mj = torch.cat([m, Mu])
    Sj = torch.cat([torch.cat([S, q], 1), torch.cat([q.T, Vu], 1)])
    Md, Vd, Cd = gp_moments(dynamics, Mj, Sj)
    qd = (Sj @ Cd)[:nx]  # cov(x, Δ)
    return m + Md, symmetrise(S + Vd + qd + qd.T)


def saturating_cost(m: torch.Tensor, S: torch.Tensor, target: float, width: float) -> torch.Tensor:
    """``E[1 − exp(−½ (x − z)ᵀ W (x − z))]``, ``W = diag(1, 0, …) / width²`` (``lossSat``).

    With ``W`` on the angle only, ``det(I + SW) = 1 + S₀₀/width²`` and
    ``δᵀ W (I + SW)⁻¹ δ = δ₀² / (width² + S₀₀)``, so the general formula reduces to the
    angle's mean and variance.
    """
    w2 = width * width
    s = S[0, 0]
    return 1.0 - torch.exp(-0.5 * (m[0] - target) ** 2 / (w2 + s)) / torch.sqrt(1.0 + s / w2)
