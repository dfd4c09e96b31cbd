"""PILCO's RBF-network policy (pilco's ``congp``) and the moments of its squashed control at
a Gaussian state (``conCat(congp, gSat)``)."""

from __future__ import annotations

import math

import torch

from pmoloc import seeding
from pmoloc.errors import ModelError
from pmoloc.models.moments.posterior import SEPosterior
from pmoloc.models.moments.single import gp_moments
from pmoloc.models.moments.squash import SQUASHES
from pmoloc.models.moments.weights import OneThreadWeights, one_thread, rbf_weights

_DT = torch.float64
POLICY_NOISE_VAR = 1e-4  #: the RBF network's fixed noise variance (pilco's congp: sd 0.01)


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
            axes = torch.meshgrid(
                *[torch.linspace(0.05, 0.95, k, dtype=_DT)] * self.nx, indexing="xy"
            )
            points = torch.stack([g.T.reshape(-1) for g in axes], 1)  # MATLAB's g(:)
        else:
            seed_c = seeding.torch_seed(seed, "policy_centres")
            # the engine keeps its first point in torch's default dtype, so it is built under
            # float64: the centres then do not depend on what the process's default is
            previous = torch.get_default_dtype()
            torch.set_default_dtype(_DT)
            try:
                sobol = torch.quasirandom.SobolEngine(self.nx, scramble=True, seed=seed_c)
            finally:
                torch.set_default_dtype(previous)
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
            beta, info = OneThreadWeights.apply(K, targets)
        else:
            with one_thread():
                beta, info = rbf_weights(K, targets)
        if bool(info):  # cannot happen in exact arithmetic (σn² > 0); guard anyway
            raise ModelError("policy Gram matrix is not positive definite")
        return SEPosterior(centres, beta.T, ls, torch.ones(self.nu, dtype=_DT))  # nu x num_basis

    @staticmethod
    def mean(post: SEPosterior, x: torch.Tensor) -> torch.Tensor:
        """Pre-squash output at deterministic states ``M x nx`` -> ``M x nu``."""
        A, B = x / post.lengthscales[0], post.inputs / post.lengthscales[0]
        k = torch.exp(-0.5 * ((A[:, None, :] - B[None, :, :]) ** 2).sum(-1))
        return k @ post.beta.T
