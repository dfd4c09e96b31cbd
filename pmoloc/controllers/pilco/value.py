"""PILCO's policy evaluation and its gradient, fused (pilco-matlab ``value.m`` with
``propagated.m``, ``gp0d.m``, ``conCat``/``congp``/``gSat``, ``lossSat``).

The policy search evaluates ``J(θ) = Σ_{t=1..H} E[c(x_t)]`` and ``∂J/∂θ`` some hundred times
per reference step. Written as torch operations (:func:`~pmoloc.models.moments.propagate`) a
30-step evaluation is ~3000 tiny operations whose autograd bookkeeping costs more than their
arithmetic. :class:`TrajectoryValue` runs the same formulas in numpy -- the moments through
:func:`~pmoloc.models.moments.se_moments_forward` and their closed-form vector-Jacobian
products -- forward over the horizon, then backward (reverse mode)
by hand, accumulating the policy's adjoints. :class:`PolicyValue` makes it one autograd node,
so the policy's parametrisation (centres, targets, lengthscales -> the RBF network's weights)
stays in torch. Tested against autograd of :func:`~pmoloc.models.moments.propagate` and
against pilco-matlab's ``value.m`` (``tests/test_pilco_reference.py``: J and dJ/dθ).

Per step ``t`` (state ``x ~ N(m, S)``, normalised units; ``Sp = S + diag(noise)`` is what
the policy sees):

1. ``z = π(x)``: ``(M_z, V_z, C_z)`` (the RBF network, a mean-of-GP);
2. ``y = squash(z)``: ``(M_s, V_s, C_s)``; the control ``u = ½ + ½ y``: ``M_u``, ``V_u``,
   ``C_u = ½ C_z C_s``; ``q = S C_u = cov(x, u)``;
3. ``Δ`` from the dynamics GP at ``[x, u] ~ N([m, M_u], [[S, q], [qᵀ, V_u]])``;
4. ``m' = m + M_Δ``, ``S' = S + V_Δ + q_Δ + q_Δᵀ`` (``q_Δ = (Σ_j C_Δ)[:nx]``), symmetrised;
5. ``log q_t = −½ δ²/(w² + s) − ½ log(1 + s/w²)``, ``δ = m'_0 − r``, ``s = S'_00``:
   ``E[c(x')] = 1 − q_t``.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from pmoloc.models.moments import (
    MIN_VAR,
    SEPosterior,
    se_moments_backward,
    se_moments_forward,
)

#: the squashings as ``Σ_i a_i sin(k_i z)``: gSin and gSat = (9 sin z + sin 3z) / 8
_SQUASH_TERMS = {
    "gsin": (np.array([1.0]), np.array([1.0])),
    "gsat": (np.array([1.0, 3.0]), np.array([9.0, 1.0]) / 8.0),
}
_MIN_VAR = MIN_VAR  # the state variances' floor, as moments.symmetrise


class _Squash:
    """Moments of ``y = Σ_i a_i sin(k_i z)`` at a scalar ``z ~ N(μ, v)`` and their gradient.

    ``M = Σ a_i e^{−k_i² v/2} sin k_i μ``; ``C = V⁻¹ cov(z, y) = Σ a_i k_i e^{−k_i² v/2}
    cos k_i μ``; ``V = Σ_ij a_i a_j / 2 [A_ij cos (k_i − k_j) μ − B_ij cos (k_i + k_j) μ]``
    with ``A = e^{−(k_i−k_j)² v/2} − e^{λ}``, ``B = e^{−(k_i+k_j)² v/2} − e^{λ}``,
    ``λ = −(k_i² + k_j²) v/2``, computed as ``e^{λ+V}(−expm1(−V))`` and ``e^{λ} expm1(−V)``
    (``V = k_i k_j v ≥ 0``): finite and accurate for any ``v``; ``V`` clamped at 0.
    """

    def __init__(self, squash: str) -> None:
        k, amp = _SQUASH_TERMS[squash]
        self.k, self.amp = [float(x) for x in k], [float(x) for x in amp]

    def forward(self, mu: float, v: float):
        """``(M, V, C, cache)`` at ``z ~ N(mu, v)`` (Python floats: these are scalars)."""
        E = [math.exp(-0.5 * k * k * v) for k in self.k]
        s = [math.sin(k * mu) for k in self.k]
        co = [math.cos(k * mu) for k in self.k]
        amp, k = self.amp, self.k
        n = len(k)
        M = sum(amp[i] * E[i] * s[i] for i in range(n))
        C = sum(amp[i] * k[i] * E[i] * co[i] for i in range(n))
        V, terms = 0.0, []
        for i in range(n):
            for j in range(n):
                kd, ks, k2 = k[i] - k[j], k[i] + k[j], (k[i] ** 2 + k[j] ** 2) / 2
                Vk = k[i] * k[j] * v
                eA, eB = math.exp(-k2 * v + Vk), math.exp(-k2 * v)
                A, B = -eA * math.expm1(-Vk), eB * math.expm1(-Vk)  # e^λ expm1(±V), stable
                cd, cs = math.cos(kd * mu), math.cos(ks * mu)
                aa = amp[i] * amp[j] / 2
                V += aa * (A * cd - B * cs)
                terms.append((aa, kd, ks, k2, A, B, eA, eB, cd, cs))
        return M, max(V, 0.0), C, (mu, v, E, s, co, terms, V > 0.0)

    def backward(self, cache, gM: float, gV: float, gC: float) -> tuple[float, float]:
        """``(∂/∂μ, ∂/∂v)`` of ``gM M + gV V + gC C``."""
        mu, v, E, s, co, terms, positive = cache
        amp, k = self.amp, self.k
        gV = gV if positive else 0.0
        g_mu = g_v = 0.0
        for i in range(len(k)):
            a, kk, e = amp[i], k[i], E[i]
            g_mu += gM * a * kk * e * co[i] - gC * a * kk * kk * e * s[i]
            g_v -= 0.5 * gM * a * kk * kk * e * s[i] + 0.5 * gC * a * kk**3 * e * co[i]
        for aa, kd, ks, k2, A, B, eA, eB, cd, cs in terms:
            dA = -0.5 * kd * kd * eA + k2 * eB  # A = e^{−kd² v/2} − e^{λ}
            dB = -0.5 * ks * ks * math.exp(-0.5 * ks * ks * v) + k2 * eB
            g_mu += gV * aa * (-A * kd * math.sin(kd * mu) + B * ks * math.sin(ks * mu))
            g_v += gV * aa * (dA * cd - dB * cs)
        return g_mu, g_v


class TrajectoryValue:
    """``J`` (or the objective) of a policy over ``horizon`` steps and its gradient.

    Args:
        dynamics: the dynamics GP (a full GP on ``[x, u] -> Δx``, ``nx`` outputs).
        horizon: H, steps.
        squash: ``"gsat"`` or ``"gsin"``.
        cost_width: the saturating cost's width on the normalised angle.
        objective: ``"linear"`` (``J``) or ``"log"`` (``−log(H − J)``, the same minimisers).
        input_noise: ``nx`` variances added to the policy's input covariance, or ``None``.
    """

    def __init__(
        self,
        dynamics: SEPosterior,
        horizon: int,
        squash: str,
        cost_width: float,
        objective: str = "linear",
        input_noise: np.ndarray | None = None,
    ) -> None:
        self.dyn = (
            dynamics.inputs.detach().numpy(),
            dynamics.beta.detach().numpy(),
            dynamics.lengthscales.detach().numpy(),
            dynamics.pre,
        )
        self.H, self.w2, self.objective = int(horizon), float(cost_width) ** 2, objective
        self.squash = _Squash(squash)
        self.noise = None if input_noise is None else np.diag(np.asarray(input_noise, float))

    def __call__(self, policy: tuple, m0: np.ndarray, S0: np.ndarray, target: float):
        """Evaluate from ``x_0 ~ N(m0, S0)`` towards the normalised angle ``target``.

        Args:
            policy: ``(X, beta, ls, pre)``: the RBF network's centres ``nb x nx``, weights
                ``1 x nb``, lengthscales ``1 x nx`` (numpy) and the posterior's terms that do
                not depend on the test input (``SEPosterior.pre``).

        Returns:
            ``(loss, J, gX, gbeta, gls)``: the objective, the expected cumulative cost and
            the objective's gradient with respect to the policy's arrays.
        """
        Xp, bp, lp, pp = policy
        Xd, bd, ld, pd = self.dyn
        nx = m0.shape[0]
        sq, w2 = self.squash, self.w2
        m, S = np.asarray(m0, float), np.asarray(S0, float)
        steps, lq = [], np.empty(self.H)
        for t in range(self.H):
            Sp = S if self.noise is None else S + self.noise
            Mz, Vz, Cz, pc = se_moments_forward(m, Sp, Xp, bp, pp)
            Ms, Vs, Cs, sc = sq.forward(float(Mz[0]), float(Vz[0, 0]))
            Mu, Vu, Cu = 0.5 + 0.5 * Ms, 0.25 * Vs, 0.5 * Cs * Cz[:, 0]
            q = S @ Cu
            Mj = np.append(m, Mu)
            Sj = np.empty((nx + 1, nx + 1))
            Sj[:nx, :nx], Sj[:nx, nx], Sj[nx, :nx], Sj[nx, nx] = S, q, q, Vu
            Md, Vd, Cd, dc = se_moments_forward(Mj, Sj, Xd, bd, pd)
            SjCd = Sj @ Cd
            qd = SjCd[:nx]
            A = S + Vd + qd + qd.T
            A = 0.5 * (A + A.T)
            clamped = np.diagonal(A) < _MIN_VAR
            S_next = A + np.diag(np.where(clamped, _MIN_VAR - np.diagonal(A), 0.0))
            m_next = m + Md
            s = S_next[0, 0]
            d = m_next[0] - target
            lq[t] = -0.5 * d * d / (w2 + s) - 0.5 * math.log1p(s / w2)
            steps.append((S, Cz, Cs, Cu, Sj, Cd, pc, sc, dc, clamped, d, s))
            m, S = m_next, S_next
        J = float(np.sum(-np.expm1(lq)))
        if self.objective == "log":
            top = lq.max()
            lse = top + math.log(np.exp(lq - top).sum())
            loss, g_lq = -lse, -np.exp(lq - lse)
        else:
            loss, g_lq = J, -np.exp(lq)

        gm, gS = np.zeros(nx), np.zeros((nx, nx))
        gXp, gbp, glp = np.zeros_like(Xp), np.zeros_like(bp), np.zeros_like(lp)
        for t in range(self.H - 1, -1, -1):
            S, Cz, Cs, Cu, Sj, Cd, pc, sc, dc, clamped, d, s = steps[t]
            # the cost at x_{t+1}
            gm[0] += g_lq[t] * (-d / (w2 + s))
            gS[0, 0] += g_lq[t] * (0.5 * d * d / (w2 + s) ** 2 - 0.5 / (w2 + s))
            # S' = sym(S + V_Δ + q_Δ + q_Δᵀ) with the floor; m' = m + M_Δ
            gA = gS.copy()
            gA[np.diag_indices(nx)] *= ~clamped
            gA = 0.5 * (gA + gA.T)
            gMd, gVd = gm.copy(), gA
            g_SjCd = np.zeros((nx + 1, nx))
            g_SjCd[:nx] = 2.0 * gA
            gSj = g_SjCd @ Cd.T
            gCd = Sj.T @ g_SjCd
            gMj, gSj_d, *_ = se_moments_backward(dc, gMd, gVd, gCd, params=False)
            gSj = gSj + gSj_d
            gm = gm + gMj[:nx]
            gS = gA + gSj[:nx, :nx]
            gq = gSj[:nx, nx] + gSj[nx, :nx]
            gS = gS + np.outer(gq, Cu)  # q = S C_u
            gCu = S.T @ gq
            gMs, gVs = 0.5 * gMj[nx], 0.25 * gSj[nx, nx]
            gCz = 0.5 * Cs * gCu
            gCs = 0.5 * float(Cz[:, 0] @ gCu)
            g_mu, g_v = sq.backward(sc, gMs, gVs, gCs)
            gmp, gSp, gX, gb, gl = se_moments_backward(
                pc, np.array([g_mu]), np.array([[g_v]]), gCz[:, None], params=True
            )
            gm, gS = gm + gmp, gS + gSp
            gXp += gX
            gbp += gb
            glp += gl
        return loss, J, gXp, gbp, glp


class PolicyValue(torch.autograd.Function):
    """:class:`TrajectoryValue` as one autograd node in the policy's arrays.

    ``PolicyValue.apply(X, beta, ls, engine, m0, S0, target)`` -> ``(loss, J)``; the
    gradient of ``loss`` reaches ``X``, ``beta``, ``ls`` (``J`` is for reporting).
    """

    @staticmethod
    def forward(ctx, X, beta, ls, engine: TrajectoryValue, m0, S0, target: float):  # noqa: D102
        X, beta, ls = X.detach(), beta.detach(), ls.detach()
        post = SEPosterior(X, beta, ls, torch.ones(1, dtype=X.dtype))
        policy = (X.numpy(), beta.numpy(), ls.numpy(), post.pre)
        loss, J, gX, gb, gl = engine(policy, np.asarray(m0, float), np.asarray(S0, float), target)
        ctx.grads = (torch.from_numpy(gX), torch.from_numpy(gb), torch.from_numpy(gl))
        return torch.tensor(loss, dtype=X.dtype), torch.tensor(J, dtype=X.dtype)

    @staticmethod
    def backward(ctx, g_loss, g_J):  # noqa: D102
        if g_J is not None and bool(g_J.any()):
            raise RuntimeError("PolicyValue differentiates the loss only, not J")
        gX, gb, gl = (g_loss * g for g in ctx.grads)
        return gX, gb, gl, None, None, None, None
