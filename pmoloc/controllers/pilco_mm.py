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
:class:`RBFPolicy`        ``congp``               the RBF network's parameters
:func:`policy_moments`    ``conCat(congp, ·)``    RBF network, then squashing
:func:`propagate`         ``propagate``           one step of the joint state–action law
:func:`saturating_cost`   ``lossSat``             expected saturating cost (angle only)
========================  ======================  ======================================
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch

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


@dataclass(frozen=True)
class _Prepared:
    """Input-independent terms of :func:`gp_moments` for the ``P = E(E+1)/2`` output pairs
    ``(a, b)``, ordered ``(0,0) … (E−1,E−1)`` then ``a < b``."""

    ls2: torch.Tensor  # E x D, Λ diagonals
    iell2: torch.Tensor  # E x D, Λ⁻¹ diagonals
    c0: torch.Tensor  # E, σf² |Λ|^½
    a: torch.Tensor  # P
    b: torch.Tensor  # P
    sqrt_p: torch.Tensor  # P x D, (Λa⁻¹ + Λb⁻¹)^½
    wa: torch.Tensor  # P x D, Λa⁻¹ (Λa⁻¹ + Λb⁻¹)^-½
    wb: torch.Tensor  # P x D
    log_sf2_ab: torch.Tensor  # 2P, [log σf_a², log σf_b²]
    half_iell2_ab: torch.Tensor  # 2P x D, [Λa⁻¹; Λb⁻¹] / 2
    ones: torch.Tensor  # P x N x 1
    eye: torch.Tensor  # D x D
    W: torch.Tensor  # P x N x N, β_a β_bᵀ − [a = b] K_a⁻¹
    offset: torch.Tensor  # P, σf_a² (full GP) or POLICY_VAR_JITTER (mean-of-GP) where a = b
    scatter: torch.Tensor  # E² x P, pair values -> symmetric E x E

    @staticmethod
    def of(post: SEPosterior) -> _Prepared:
        ls, sf2, beta = post.lengthscales, post.signal_var, post.beta
        E = ls.shape[0]
        off = torch.triu_indices(E, E, 1)
        a = torch.cat([torch.arange(E), off[0]])
        b = torch.cat([torch.arange(E), off[1]])
        ls2 = ls * ls
        iell2 = 1.0 / ls2
        p = iell2[a] + iell2[b]
        sqrt_p = torch.sqrt(p)
        W = beta[a][:, :, None] * beta[b][:, None, :]
        if post.K_inv is not None:
            W = torch.cat([W[:E] - post.K_inv, W[E:]])
            diag = sf2
        else:
            diag = torch.full((E,), POLICY_VAR_JITTER, dtype=_DT)
        offset = torch.cat([diag, torch.zeros(len(a) - E, dtype=_DT)])
        scatter = torch.zeros(E * E, len(a), dtype=_DT)
        scatter[a * E + b, torch.arange(len(a))] = 1.0
        scatter[b * E + a, torch.arange(len(a))] = 1.0
        return _Prepared(
            ls2=ls2,
            iell2=iell2,
            c0=sf2 * torch.prod(ls, -1),
            a=a,
            b=b,
            sqrt_p=sqrt_p,
            wa=iell2[a] / sqrt_p,
            wb=iell2[b] / sqrt_p,
            log_sf2_ab=torch.log(sf2)[torch.cat([a, b])],
            half_iell2_ab=0.5 * iell2[torch.cat([a, b])],
            ones=torch.ones(len(a), post.inputs.shape[0], 1, dtype=_DT),
            eye=torch.eye(ls.shape[1], dtype=_DT),
            W=W,
            offset=offset,
            scatter=scatter,
        )


class _WeightedExpSum(torch.autograd.Function):
    """``s_p = Σ_nm W_pnm exp((A_p B_pᵀ)_nm)`` for ``P x N x K`` and ``P x M x K`` factors.

    The ``P x N x N`` matrices of :func:`gp_moments` dominate its cost at large ``N``; this
    fuses them (one product, one in-place ``exp``, one in-place weighting) and keeps a single
    ``N x N`` matrix per pair for the backward pass, ``∂s/∂A = (W ⊙ e^{ABᵀ}) B``.
    """

    @staticmethod
    def forward(ctx, A: torch.Tensor, B: torch.Tensor, W: torch.Tensor) -> torch.Tensor:
        Q = torch.bmm(A, B.transpose(1, 2)).exp_()
        if W.requires_grad:  # a policy: ∂s/∂W = e^{ABᵀ} is needed too
            G = W * Q
            ctx.save_for_backward(A, B, G, Q)
        else:
            G = Q.mul_(W)
            ctx.save_for_backward(A, B, G)
        return G.sum((1, 2))

    @staticmethod
    def backward(ctx, g: torch.Tensor):
        A, B, G, *Q = ctx.saved_tensors
        g3 = g[:, None, None]
        gA = g3 * torch.bmm(G, B) if ctx.needs_input_grad[0] else None
        gB = g3 * torch.bmm(G.transpose(1, 2), A) if ctx.needs_input_grad[1] else None
        gW = g3 * Q[0] if Q and ctx.needs_input_grad[2] else None
        return gA, gB, gW


def symmetrise(S: torch.Tensor, min_var: float = 1e-12) -> torch.Tensor:
    """``(S + Sᵀ)/2`` with the diagonal clamped below at ``min_var`` (differentiably)."""
    S = 0.5 * (S + S.transpose(-1, -2))
    d = S.diagonal(dim1=-2, dim2=-1)
    return S + torch.diag_embed(torch.relu(min_var - d))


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

    Args:
        post: the GP; ``post.inputs`` is ``N x D``.
        m: ``D`` input mean.
        S: ``D x D`` input covariance.

    Returns:
        ``(M, V, C)``: ``E`` mean, ``E x E`` covariance, ``D x E`` ``S⁻¹ cov(z, f)``.
    """
    pre = post.pre
    E, P = pre.ls2.shape[0], pre.a.shape[0]
    eye = pre.eye
    nu = post.inputs - m  # N x D
    SL = S + torch.diag_embed(pre.ls2)  # E x D x D
    tL = nu @ torch.linalg.inv(SL)  # E x N x D, ν (S + Λ)⁻¹
    lb = torch.exp(-0.5 * (nu * tL).sum(-1)) * post.beta  # E x N
    c = pre.c0 / torch.sqrt(torch.linalg.det(SL))
    M = c * lb.sum(-1)
    C = (tL.transpose(-1, -2) @ lb[:, :, None])[:, :, 0].T * c  # D x E

    k = (pre.log_sf2_ab - (nu * nu) @ pre.half_iell2_ab.T).T  # 2P x N: log k_a, log k_b
    G = pre.sqrt_p[:, :, None] * S * pre.sqrt_p[:, None, :] + eye  # P x D x D
    T = 0.5 * (eye - torch.linalg.inv(G))
    wa, wb = nu * pre.wa[:, None, :], nu * pre.wb[:, None, :]  # P x N x D
    waT = wa @ T
    ones = pre.ones
    left = torch.cat([2.0 * waT, (k[:P] + (waT * wa).sum(-1))[:, :, None], ones], -1)
    right = torch.cat([wb, ones, (k[P:] + ((wb @ T) * wb).sum(-1))[:, :, None]], -1)
    second = _WeightedExpSum.apply(left, right, pre.W) / torch.sqrt(torch.linalg.det(G))
    V = (pre.scatter @ (second + pre.offset)).reshape(E, E) - M[:, None] * M[None, :]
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
    q = torch.exp(-(v[:, None] + v[None, :]) / 2)  # e^{λ}; e^{λ ± V} − e^{λ} = e^{λ} expm1(±V)
    S = torch.expm1(V) * torch.cos(m[:, None] - m[None, :]) - torch.expm1(-V) * torch.cos(
        m[:, None] + m[None, :]
    )
    S = (e[:, None] * e[None, :] / 2) * q * S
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


class RBFPolicy:
    """The RBF network ``π(x) = k(x, c) (K + σn² I)⁻¹ y`` with all parameters in one vector.

    ``theta = [centres (num_basis x nx), targets (num_basis x nu), log lengthscales (nx)]``;
    the signal variance is 1 and ``σn² = POLICY_NOISE_VAR`` (fixed, pilco's ``congp``).
    """

    def __init__(self, num_basis: int, nx: int, nu: int = 1) -> None:
        self.num_basis, self.nx, self.nu = num_basis, nx, nu

    def initial(self, seed: int, lengthscale: float) -> torch.Tensor:
        """Centres spread over the normalised state box ``[0, 1]^nx`` (scrambled Sobol),
        targets ``0.1 · N(0, 1)`` (pilco's initialisation), lengthscales ``lengthscale``."""
        sobol = torch.quasirandom.SobolEngine(self.nx, scramble=True, seed=seed)
        centres = sobol.draw(self.num_basis, dtype=_DT)
        gen = torch.Generator().manual_seed(seed)
        targets = 0.1 * torch.randn(self.num_basis, self.nu, generator=gen, dtype=_DT)
        log_ls = torch.full((self.nx,), math.log(lengthscale), dtype=_DT)
        return torch.cat([centres.reshape(-1), targets.reshape(-1), log_ls])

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
        L, info = torch.linalg.cholesky_ex(K)
        if bool(info):  # cannot happen in exact arithmetic (σn² > 0); guard anyway
            raise ModelError("policy Gram matrix is not positive definite")
        beta = torch.cholesky_solve(targets, L).T  # nu x num_basis
        return SEPosterior(centres, beta, ls, torch.ones(self.nu, dtype=_DT))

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
