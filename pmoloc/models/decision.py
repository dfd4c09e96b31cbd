"""The decision cache: GP predictions for one state and ``M`` candidate controls (docs/method.md).

A decision asks the GP (:class:`~pmoloc.models.gp.GPDynamicsModel`) for the next state at one
state ``x`` under ``M`` candidate controls ``u_m``. The SE-ARD kernel factorises,
``k([x, u], z_i) = sf² a_i(x) b_i(u)``, and for a scalar control every
``b_i(u) = exp(−(u − u_i)² / 2ℓ²)`` is a smooth function on the normalised control range
``[0, 1]``. (With history, ``GPConfig.history``, the lagged states and commands are known at
decision time: they belong to the state factor ``a_i``, and only ``u_t`` is the control.)
Once per fit and output, :class:`ControlExpansion` expands it for all ``N``
fitted points at once::

    b_i(u) ≈ Σ_{j<n} A_ji T_j(2u − 1),   A ≈ W Q,   so   b(U) ≈ P(U) Q,   P(U) = T(U) W,

a Chebyshev series (``n`` terms, chosen from the decay of the coefficients: ``n`` ~ 6/ℓ for
a control lengthscale ℓ) whose ``n x N`` coefficient matrix is compressed by a truncated SVD
(``W``: ``n x r`` orthonormal, ``Q``: ``r x N``; 630 fits on sim A/B/C: ``ℓ`` ≥ 0.09, ``n`` ≤ 53,
``r`` 7-34). Both truncations are chosen so that ``max |b − P Q| ≤ tol`` (default 1e-14,
measured ≤ 7e-15) on the whole range. For *any* candidate set, drawn anew each decision or
fixed (the grid), with ``Vc = L⁻¹ (Q diag(sf² a(x)))ᵀ`` (``N x r``, one triangular solve)::

    mean = P (Vcᵀ β),   k*ᵀ K⁻¹ k* = diag(P (Vcᵀ Vc) Pᵀ),

``O(N² r)`` for the solve plus ``O(M n r + M r²)`` for the candidates, instead of
``O(M N²)`` and ``M N`` kernel evaluations. Against the direct prediction the mean agrees to
~1e-10 and the variance to ~1e-9 relative (``tests/test_decision.py``): the level at which two
direct computations disagree. Points appended since the fit (rank-one updates,
``GPDynamicsModel.append``) enter exactly through their ``M x k`` cross-covariances.

The direct path (the ``M x N`` kernel and ``M`` right-hand sides) is used when it is cheaper
(``M`` about ``r`` or smaller), when the control is not scalar, when a candidate lies
outside the control range, and when a short control lengthscale would need more than
``max_degree`` terms.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import scipy.fft
import torch

from pmoloc.models.factor import AppendedBlock, PosteriorFactor
from pmoloc.models.linalg import trsm

TOL = 1e-14
"""Default bound of the expansion's error ``max |b − P Q|`` (``b ≤ 1``)."""
MAX_DEGREE = 256
"""Default largest number of Chebyshev terms before falling back to the direct path."""
_COEF_FRACTION = 0.125  # the neglected Chebyshev coefficients are below this times tol
_SVD_FRACTION = 0.25  # and the 2-norm of each point's coefficients dropped by the SVD
_LAZY_MIN_M = 16  # an unprepared expansion is built by the first call with at least this M
_EXP_FLOPS = 20.0  # one kernel evaluation (exp) in multiply-adds, for the cost model
_SLACK = 1e-12  # candidates this far outside [0, 1] (rounding) still use the expansion


def chebyshev_basis(s: np.ndarray, n: int) -> np.ndarray:
    """``T_0 … T_{n−1}`` at the points ``s`` (``M``, in ``[−1, 1]``), ``n x M``, by the
    three-term recurrence (stable on ``[−1, 1]``)."""
    T = np.empty((n, len(s)))
    T[0] = 1.0
    if n > 1:
        T[1] = s
    s2 = 2.0 * s
    for j in range(2, n):
        np.multiply(s2, T[j - 1], out=T[j])
        T[j] -= T[j - 2]
    return T


@dataclass(frozen=True)
class ControlExpansion:
    """``b_i(u) = exp(−(u − u_i)² / 2ℓ²) ≈ (T(2u − 1) W Q)_i`` on ``u ∈ [0, 1]``.

    Attributes:
        W: ``n x r`` orthonormal combinations of the first ``n`` Chebyshev polynomials.
        Q: ``r x N`` coefficients of the ``N`` fitted points.
        bound: ``max |b − P Q|`` over the fitted points and the ``m >= 2n`` Chebyshev points
            of the construction (``≤ tol``; the first neglected terms, well resolved there,
            dominate the error on the whole range).
    """

    W: np.ndarray
    Q: np.ndarray
    bound: float

    @property
    def degree(self) -> int:
        """``n``, the number of Chebyshev terms."""
        return self.W.shape[0]

    @property
    def rank(self) -> int:
        """``r``, the rank after compression."""
        return self.W.shape[1]

    @classmethod
    def build(
        cls, u: np.ndarray, lengthscale: float, tol: float = TOL, max_degree: int = MAX_DEGREE
    ) -> ControlExpansion | None:
        """Expand the control factor of the fitted controls ``u`` (``N``, normalised).

        The Chebyshev coefficients of every distinct ``b_i`` are computed by a DCT at
        ``m`` Chebyshev points (``m`` = 64, 128, … until ``n <= m / 2``); ``n`` is the fewest
        terms such that every neglected coefficient is below ``tol / 8``; ``r`` the fewest left
        singular vectors of the ``n x n_distinct`` coefficients that leave each point's
        coefficient vector a residual below ``tol / 4`` (``Q = Wᵀ A``, a projection: exact per
        point); the error of the result, measured at the ``m`` points, must not exceed
        ``tol`` (else ``r = n`` is tried).

        Args:
            u: ``N`` fitted controls, normalised (the range is ``[0, 1]``).
            lengthscale: the kernel's control lengthscale, normalised.
            tol: bound of the error ``max |b − P Q|``; below ~3e-15 rounding forbids it.
            max_degree: the largest ``n`` allowed.

        Returns:
            The expansion, or ``None`` when it would need more than ``max_degree`` terms (a
            control lengthscale below ~6 / max_degree of the range, 0.02 by default) or the
            tolerance cannot be met.
        """
        vals, inverse = np.unique(np.asarray(u, float), return_inverse=True)
        m = 64
        while True:
            nodes = 0.5 * (np.cos(np.pi * (np.arange(m) + 0.5) / m) + 1.0)  # in [0, 1]
            F = np.exp(-0.5 * ((nodes[:, None] - vals[None, :]) / lengthscale) ** 2)
            A = scipy.fft.dct(F, type=2, axis=0) / m  # m x n_distinct Chebyshev coefficients
            A[0] *= 0.5
            tail = np.maximum.accumulate(np.abs(A).max(1)[::-1])[::-1]  # max |A_{≥j}|
            below = np.flatnonzero(tail <= _COEF_FRACTION * tol)
            n = max(int(below[0]), 1) if len(below) else m
            if n <= m // 2:
                break
            if m >= 2 * max_degree:
                return None
            m *= 2
        if n > max_degree:
            return None
        Uf = np.linalg.svd(A[:n], full_matrices=False)[0]  # n x n
        C = Uf.T @ A[:n]  # coefficients in the SVD basis (projected: exact per column)
        resid = np.sqrt(np.cumsum((C * C)[::-1], axis=0)[::-1].max(1))  # max_i |C_{≥k, i}|
        ok = np.flatnonzero(resid <= _SVD_FRACTION * tol)
        T = chebyshev_basis(2.0 * nodes - 1.0, n).T  # m x n
        for r in dict.fromkeys((max(int(ok[0]), 1) if len(ok) else n, n)):
            # the error, measured at the m >= 2n points (the neglected terms are resolved)
            W, Qd = np.ascontiguousarray(Uf[:, :r]), C[:r]
            err = float(np.abs(F - (T @ W) @ Qd).max())
            if err <= tol:
                break
        else:
            return None
        return cls(W, np.ascontiguousarray(Qd[:, inverse]), err)

    def basis(self, u: np.ndarray) -> np.ndarray:
        """``P(u) = T(2u − 1) W`` (``M x r``) for normalised controls ``u`` (``M``, in
        ``[0, 1]``)."""
        s = np.clip(2.0 * np.asarray(u, float) - 1.0, -1.0, 1.0)
        return chebyshev_basis(s, self.degree).T @ self.W


class FactoredModel(Protocol):
    """What the decision cache reads from a model
    (:class:`~pmoloc.models.gp.GPDynamicsModel`): the normalisation of its state and control
    inputs, its current factor and the points appended to it."""

    ns: int
    nu: int
    s_low: np.ndarray
    s_scale: np.ndarray
    u_low: np.ndarray
    u_scale: np.ndarray

    @property
    def factor(self) -> PosteriorFactor: ...

    @property
    def block(self) -> AppendedBlock | None: ...


@dataclass
class CandidateSet:
    """One candidate array and what the cache derived from it.

    Attributes:
        U: ``M x nu`` candidates, physical units (a copy).
        Un: the same, normalised.
        inside: all candidates lie in the control range (so the expansion applies).
        P: per output, the basis ``P(U)`` (``M x r``) of the expansion path.
        b: per output, the dense control factor (``M x N``) of the direct path.
    """

    U: np.ndarray
    Un: np.ndarray
    inside: bool
    P: dict[int, np.ndarray] = field(default_factory=dict)
    b: dict[int, np.ndarray] = field(default_factory=dict)


class DecisionCache:
    """What decisions need from one factorised posterior, built once and reused.

    Per output: the state factor (:meth:`state_factor`) and the control expansion
    (:meth:`expansion`); for the last candidate array, its basis ``P`` (or its dense control
    factor on the direct path), so a fixed array (the grid) costs nothing after its first
    use. Bound to the model's factor at creation (``GPDynamicsModel.decisions`` makes a new
    one after every fit and fold); points appended since are read from the model at every
    call. Holds the model by a weak reference (no reference cycle).

    Args:
        model: the fitted model.
        tol: bound of the expansion's error, see :class:`ControlExpansion`.
        max_degree: largest number of Chebyshev terms (beyond it: the direct path).
    """

    def __init__(
        self, model: FactoredModel, tol: float = TOL, max_degree: int = MAX_DEGREE
    ) -> None:
        self._model = weakref.ref(model)
        self.tol, self.max_degree = tol, max_degree
        # the "state" factor covers the first ns input columns: the state and, with
        # history (a NARX model), the lagged states and commands, all known at decision time
        self.nx, self.nu = model.ns, model.nu
        self._x_low, self._x_scale = model.s_low, model.s_scale
        self._u_low, self._u_scale = model.u_low, model.u_scale
        self._factor = f = model.factor
        self._L, self._beta = f.L, f.beta[..., 0].numpy()  # E x N x N, E x N
        self._Z = f.Z.numpy()  # N x D
        self._ls = f.lengthscales.numpy()  # E x D
        self._sf2, self._sn2 = f.signal_var.numpy(), f.noise_var.numpy()  # E
        self._state: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._expansion: dict[int, ControlExpansion | None] = {}
        self._candidates: CandidateSet | None = None
        self._at: tuple[bytes, dict] | None = None  # the last state's solves (_state_solve)

    def prepare(self, outputs: tuple[int, ...], U: np.ndarray | None = None) -> None:
        """Build the expansions of ``outputs`` (and the basis of a fixed candidate array
        ``U``, ``M x nu``) now -- right after a fit, so that no decision pays for them."""
        for e in outputs:
            self.state_factor(e)
            self.expansion(e)
        if U is not None:
            cand = self._candidate_set(np.asarray(U, float).reshape(-1, self.nu))
            for e in outputs:
                self._control_factor(cand, e)

    @property
    def candidates(self) -> CandidateSet | None:
        """The last candidate array and what was derived from it (``None``: none yet)."""
        return self._candidates

    @property
    def expanded(self) -> tuple[int, ...]:
        """The outputs whose control expansion has been attempted (built, or found
        unavailable: :meth:`expansion` is then ``None``)."""
        return tuple(self._expansion)

    def expansion(self, e: int) -> ControlExpansion | None:
        """The control expansion of output ``e`` (``None``: not available, direct path)."""
        if e not in self._expansion:
            self._expansion[e] = None
            if self.nu == 1:
                u, ls = self._Z[:, self.nx], float(self._ls[e, self.nx])
                self._expansion[e] = ControlExpansion.build(u, ls, self.tol, self.max_degree)
        return self._expansion[e]

    def state_factor(self, e: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Scaled state inputs ``Xs = X / ℓ`` (``N x nx``), ``c = log sf² − |Xs|²/2`` (``N``)
        and ``1/ℓ`` (``nx``) of output ``e``: then ``sf² a(x) = exp(Xs xs + c − |xs|²/2)``,
        ``xs = x / ℓ`` (one matrix-vector product per decision)."""
        if e not in self._state:
            inv_ls = 1.0 / self._ls[e, : self.nx]
            Xs = self._Z[:, : self.nx] * inv_ls
            c = math.log(float(self._sf2[e])) - 0.5 * (Xs * Xs).sum(1)
            self._state[e] = (Xs, c, inv_ls)
        return self._state[e]

    def path(self, e: int, M: int) -> str:
        """``"expansion"`` or ``"direct"``: the path of output ``e`` for ``M`` candidates in
        the control range (whichever costs fewer multiply-adds; both are exact). An
        expansion not yet built is built here if ``M >= 16``."""
        exp = self._expansion.get(e) if M < _LAZY_MIN_M else self.expansion(e)
        if exp is None:
            return "direct"
        N, n, r = len(self._Z), exp.degree, exp.rank
        cost = r * N * (N + r) + M * r * (n + r)
        return "expansion" if cost < M * N * (N + _EXP_FLOPS) else "direct"

    def _candidate_set(self, U: np.ndarray) -> CandidateSet:
        """The cache entry of candidates ``U`` (``M x nu``), new unless ``U`` equals the last
        (compared by value: an array changed in place is a new set)."""
        cand = self._candidates
        if cand is None or cand.U.shape != U.shape or not np.array_equal(cand.U, U):
            Un = (U - self._u_low) / self._u_scale
            inside = bool(Un.min() >= -_SLACK and Un.max() <= 1.0 + _SLACK)
            cand = CandidateSet(U.copy(), Un, inside)
            self._candidates = cand
        return cand

    def _control_factor(self, cand: CandidateSet, e: int) -> tuple[str, np.ndarray]:
        """``("expansion", P)`` (``M x r``) or ``("direct", b)`` (``M x N``) for output ``e``."""
        if e in cand.P:
            return "expansion", cand.P[e]
        if e in cand.b:
            return "direct", cand.b[e]
        if cand.inside and self.path(e, len(cand.Un)) == "expansion":
            cand.P[e] = self._expansion[e].basis(cand.Un[:, 0])
            return "expansion", cand.P[e]
        d = (cand.Un[:, None, :] - self._Z[None, :, self.nx :]) / self._ls[e, self.nx :]
        cand.b[e] = np.exp(-0.5 * (d * d).sum(-1))
        return "direct", cand.b[e]

    def _state_solve(
        self, xn: np.ndarray, e: int, a: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``Vc = L⁻¹ (Q diag(a))ᵀ``, ``Vcᵀ β`` and ``Vcᵀ Vc`` of output ``e`` at the
        normalised state ``xn``: they depend on the state only, so the last state's are kept
        (a receding-horizon decision asks about one state for several candidate sets)."""
        key = xn.tobytes()
        if self._at is None or self._at[0] != key:
            self._at = (key, {})
        solved = self._at[1]
        if e not in solved:
            Vc = trsm(self._L[e], (self._expansion[e].Q * a).T)  # N x r
            solved[e] = (Vc, Vc.T @ self._beta[e], Vc.T @ Vc)
        return solved[e]

    def predict(
        self, x: np.ndarray, U: np.ndarray, outputs: tuple[int, ...]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Normalised ``Δx`` mean and variance (noise included) for one state and ``M``
        candidates.

        The small arithmetic around the solve is numpy on views of the cached tensors: a
        decision is a dozen small operations, and numpy's per-call overhead is a fifth of
        torch's.

        Args:
            x: ``(ns,)`` state, physical units (with history: the NARX state, see
                ``GPDynamicsModel.augment``).
            U: ``M x nu`` candidate controls, physical units.
            outputs: which outputs to compute.

        Returns:
            ``M x len(outputs)`` means and variances.
        """
        model = self._model()
        xn = (np.asarray(x, float) - self._x_low) / self._x_scale
        cand = self._candidate_set(np.asarray(U, float).reshape(-1, self.nu))
        blk = None if model is None or model.factor is not self._factor else model.block
        M = len(cand.Un)
        mean = np.empty((M, len(outputs)))
        var = np.empty_like(mean)
        for j, e in enumerate(outputs):
            Xs, c, inv_ls = self.state_factor(e)
            xs = xn * inv_ls
            a = np.exp(Xs @ xs + (c - 0.5 * (xs @ xs)))  # N, sf² included
            L, beta = self._L[e], self._beta[e]
            kind, F = self._control_factor(cand, e)
            if kind == "expansion":  # ks ≈ P (Q diag(a)); L⁻¹ ksᵀ ≈ Vc Pᵀ
                Vc, Vcb, VcVc = self._state_solve(xn, e, a)
                mu = F @ Vcb
                quad = np.einsum("ij,ij->i", F @ VcVc, F)
                WV = None if blk is None else (blk.W[e].numpy().T @ Vc) @ F.T  # k x M
            else:
                V1 = trsm(L, (F * a).T)  # N x M
                mu, quad = V1.T @ beta, np.einsum("ij,ij->j", V1, V1)
                WV = None if blk is None else blk.W[e].numpy().T @ V1
            if blk is not None:  # the M x k cross-covariances to the appended points, exact
                Zc = np.hstack([np.broadcast_to(xn, (M, self.nx)), cand.Un])
                ks2 = self._factor.kernel(torch.from_numpy(Zc), e, blk.Z).numpy()
                dm, dq = blk.terms(e, ks2, WV)
                mu, quad = mu + dm, quad + dq
            mean[:, j] = mu
            var[:, j] = np.maximum(self._sf2[e] - quad, 0.0) + self._sn2[e]
        return mean, var
