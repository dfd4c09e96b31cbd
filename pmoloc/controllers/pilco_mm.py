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
:func:`sin_moments`       ``gSin``                ``e · sin(z)``
:func:`sat_moments`       ``gSat``                ``(9 sin z + sin 3z) / 8``
:func:`policy_moments`    ``conCat(congp, ·)``    RBF network, then squashing
:func:`propagate`         ``propagate``           one step of the joint state–action law
:func:`saturating_cost`   ``lossSat``             expected saturating cost (angle only)
========================  ======================  ======================================
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

_DT = torch.float64
POLICY_VAR_JITTER = 1e-6  #: added to the RBF network's output variance, as pilco's gp2d does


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


def symmetrise(S: torch.Tensor, min_var: float = 1e-12) -> torch.Tensor:
    """``(S + Sᵀ)/2`` with the diagonal clamped below at ``min_var`` (differentiably)."""
    S = 0.5 * (S + S.transpose(-1, -2))
    d = S.diagonal(dim1=-2, dim2=-1)
    return S + torch.diag_embed(torch.relu(min_var - d))


def gp_moments(
    post: SEPosterior, m: torch.Tensor, S: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Moments of ``E`` SE-kernel GPs at a Gaussian input ``z ~ N(m, S)``.

    With ``ν_n = z_n − m``, ``Λ_a = diag(ℓ_a²)``:

    * mean ``μ_a = σf_a² |SΛ_a⁻¹ + I|^(−½) Σ_n β_an exp(−½ ν_nᵀ (S + Λ_a)⁻¹ ν_n)``;
    * ``C[:, a] = S⁻¹ cov(z, f_a) = Σ_n β_an q_an (S + Λ_a)⁻¹ ν_n``;
    * ``E[f_a f_b] = |R|^(−½) β_aᵀ Q β_b`` with ``R = S(Λ_a⁻¹ + Λ_b⁻¹) + I`` and
      ``Q_ij = k_a(z_i, m) k_b(z_j, m) exp(½ ζ_ijᵀ R⁻¹ S ζ_ij)``, ``ζ_ij = Λ_a⁻¹ν_i + Λ_b⁻¹ν_j``;
      for ``a = b`` and a full GP (``post.K_inv`` given, pilco's ``gp0``) the expected latent
      variance ``σf_a² − |R|^(−½) tr(K_a⁻¹ Q)`` is added (noise excluded); a mean-of-GP
      (pilco's ``gp2``, the RBF policy) adds :data:`POLICY_VAR_JITTER` instead.

    Args:
        post: the GP; ``post.inputs`` is ``N x D``.
        m: ``D`` input mean.
        S: ``D x D`` input covariance.

    Returns:
        ``(M, V, C)``: ``E`` mean, ``E x E`` covariance, ``D x E`` ``S⁻¹ cov(z, f)``.
    """
    X, beta, ls, sf2 = post.inputs, post.beta, post.lengthscales, post.signal_var
    E, D = ls.shape
    eye = torch.eye(D, dtype=_DT)
    nu = X - m  # N x D
    iL = 1.0 / ls  # E x D
    inp = nu * iL[:, None, :]  # E x N x D
    B = iL[:, :, None] * S * iL[:, None, :] + eye  # E x D x D (symmetric)
    t = torch.linalg.solve(B, inp.transpose(-1, -2)).transpose(-1, -2)  # inp B⁻¹
    lb = torch.exp(-0.5 * (inp * t).sum(-1)) * beta  # E x N
    c = sf2 / torch.sqrt(torch.linalg.det(B))
    M = c * lb.sum(-1)
    C = (c[:, None] * torch.einsum("end,en->ed", t * iL[:, None, :], lb)).T  # D x E

    # Second moments over the output pairs a <= b (E(E+1)/2 of them), batched as P.
    a, b = torch.triu_indices(E, E)
    k = torch.log(sf2)[:, None] - 0.5 * (inp * inp).sum(-1)  # E x N, log k(z_n, m)
    iell2 = iL * iL
    ii = nu * iell2[:, None, :]  # E x N x D
    R = S * (iell2[a] + iell2[b])[:, None, :] + eye  # P x D x D, S diag(Λa⁻¹ + Λb⁻¹) + I
    Q2 = torch.linalg.solve(R, S.expand(len(a), D, D)) / 2.0
    Q2 = 0.5 * (Q2 + Q2.transpose(-1, -2))  # R⁻¹S/2 is symmetric in exact arithmetic
    ia, ib = ii[a], ii[b]  # P x N x D
    iaQ = ia @ Q2
    ka = k[a] + (iaQ * ia).sum(-1)
    kb = k[b] + ((ib @ Q2) * ib).sum(-1)
    L = torch.exp(ka[:, :, None] + kb[:, None, :] + 2.0 * iaQ @ ib.transpose(-1, -2))  # P x N x N
    tR = 1.0 / torch.sqrt(torch.linalg.det(R))
    second = tR * torch.einsum("pn,pnm,pm->p", beta[a], L, beta[b])
    d = torch.nonzero(a == b).squeeze(-1)  # the pairs a = b
    if post.K_inv is not None:
        latent = sf2 - tR[d] * torch.einsum("enm,enm->e", post.K_inv, L[d])
    else:
        latent = torch.full((E,), POLICY_VAR_JITTER, dtype=_DT)
    second = second.index_add(0, d, latent)
    V = torch.zeros(E, E, dtype=_DT).index_put((a, b), second)
    V = V + torch.triu(V, 1).T - M[:, None] * M[None, :]
    return M, V, C


def sin_moments(
    m: torch.Tensor, V: torch.Tensor, e: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Moments of ``y = e ⊙ sin(z)``, ``z ~ N(m, V)`` (pilco's ``gSin``; ``K``-vectors).

    ``E[y_i] = e_i exp(−V_ii/2) sin m_i``;
    ``cov(y_i, y_j) = e_i e_j / 2 [(e^{λ_ij + V_ij} − e^{λ_ij}) cos(m_i − m_j)
    − (e^{λ_ij − V_ij} − e^{λ_ij}) cos(m_i + m_j)]``, ``λ_ij = −(V_ii + V_jj)/2``;
    ``V⁻¹ cov(z, y) = diag(e exp(−V_ii/2) cos m)`` (exact for any Gaussian ``z``).

    Returns:
        ``(M, S, C)``: ``K`` mean, ``K x K`` covariance, ``K x K`` ``V⁻¹ cov(z, y)``.
    """
    v = V.diagonal()
    M = e * torch.exp(-v / 2) * torch.sin(m)
    lq = -(v[:, None] + v[None, :]) / 2
    q = torch.exp(lq)
    S = (torch.exp(lq + V) - q) * torch.cos(m[:, None] - m[None, :]) - (
        torch.exp(lq - V) - q
    ) * torch.cos(m[:, None] + m[None, :])
    S = e[:, None] * e[None, :] * S / 2
    C = torch.diag(e * torch.exp(-v / 2) * torch.cos(m))
    return M, S, C


def sat_moments(
    m: torch.Tensor, V: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Moments of the squashing ``y = (9 sin z + sin 3z)/8`` (pilco's ``gSat``), ``z ~ N(m, V)``.

    As pilco-matlab: augment ``z`` to ``[z, 3z]`` (a degenerate Gaussian), apply
    :func:`sin_moments` with amplitudes ``[9/8, 1/8]`` and sum the two halves.

    Returns:
        ``(M, S, C)``: ``K`` mean, ``K x K`` covariance, ``K x K`` ``V⁻¹ cov(z, y)``.
    """
    K = m.shape[0]
    eye = torch.eye(K, dtype=_DT)
    P = torch.cat([eye, 3.0 * eye])  # 2K x K
    ones = torch.ones(K, dtype=_DT)
    M2, S2, C2 = sin_moments(P @ m, P @ V @ P.T, torch.cat([9.0 * ones, ones]) / 8.0)
    Ps = torch.cat([eye, eye], 1)  # K x 2K: sum of the halves
    return Ps @ M2, symmetrise(Ps @ S2 @ Ps.T, 0.0), P.T @ C2 @ Ps.T


SQUASHES = {"gsat": sat_moments, "gsin": lambda m, V: sin_moments(m, V, torch.ones_like(m))}


def squash_point(z: torch.Tensor, squash: str) -> torch.Tensor:
    """The squashing function itself (deterministic input), in ``[−1, 1]``."""
    return (9.0 * torch.sin(z) + torch.sin(3.0 * z)) / 8.0 if squash == "gsat" else torch.sin(z)


def policy_moments(
    policy: SEPosterior, m: torch.Tensor, S: torch.Tensor, squash: str = "gsat"
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """RBF-network policy followed by squashing into the normalised control box ``[0, 1]``.

    ``u = ½ + ½ squash(π(x))`` with ``π`` the mean of the GP ``policy`` (pilco's
    ``conCat(@congp, @gSat)`` with the symmetric ``maxU`` mapped to ``[u_min, u_max]``).
    ``S⁻¹ cov(x, u) = C_π · C_squash / 2`` (``cov(x, y) = cov(x, z) V_z⁻¹ cov(z, y)`` for a
    Gaussian ``(x, z)``, as ``conCat`` chains it).

    Returns:
        ``(M, V, C)``: ``nu`` mean, ``nu x nu`` covariance, ``nx x nu`` ``S⁻¹ cov(x, u)``.
    """
    Mz, Vz, Cz = gp_moments(policy, m, S)
    Ms, Vs, Cs = SQUASHES[squash](Mz, Vz)
    return 0.5 + 0.5 * Ms, 0.25 * Vs, 0.5 * (Cz @ Cs)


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
