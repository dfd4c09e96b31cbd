"""Moments of the squashing functions that keep PILCO's control in range: ``e · sin(z)``
(pilco's ``gSin``) and ``(9 sin z + sin 3z) / 8`` (``gSat``), at a Gaussian input."""

from __future__ import annotations

import functools

import torch

from pmoloc.models.moments.posterior import symmetrise

_DT = torch.float64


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
