"""One step of PILCO's state distribution (pilco-matlab's ``propagate``) and the expected
saturating cost (``lossSat``)."""

from __future__ import annotations

import torch

from pmoloc.models.moments.policy import policy_moments
from pmoloc.models.moments.posterior import SEPosterior, symmetrise
from pmoloc.models.moments.single import gp_moments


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
