"""The fitted SE-ARD GP as moment matching needs it (:class:`SEPosterior`), and what the
moments of one posterior share whatever the test input (:class:`Prepared`)."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

POLICY_VAR_JITTER = 1e-6  #: added to the RBF network's output variance, as pilco's gp2d does
MIN_VAR = 1e-12  #: the floor of a propagated state variance (:func:`symmetrise`)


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
    def pre(self) -> Prepared:
        """Quantities that do not depend on the test input, computed once per posterior."""
        return Prepared.of(self)


def symmetrise(S: torch.Tensor, min_var: float = MIN_VAR) -> torch.Tensor:
    """``(S + Sᵀ)/2`` with the diagonal clamped below at ``min_var`` (differentiably)."""
    S = 0.5 * (S + S.transpose(-1, -2))
    d = S.diagonal(dim1=-2, dim2=-1)
    return S + torch.diag_embed(torch.relu(min_var - d))


@dataclass(frozen=True)
class Prepared:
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
    left: np.ndarray  # P x N x (D+2) work arrays of the exponent's factors: rows [2 uᵀT, ·, 1]
    right: np.ndarray  # P x (D+2) x N: columns [v, 1, ·]
    vx: np.ndarray  # P x N x (D+1): [v, 1]
    ux: np.ndarray  # P x N x (D+1): [u, 1]

    @property
    def mean(self) -> bool:
        return self.W is None

    @functools.cached_property
    def W_np(self) -> np.ndarray:
        """``W`` as a numpy array (a view of the tensor)."""
        return self.W.numpy()

    @functools.cached_property
    def work(self) -> np.ndarray:
        """``P x N x N`` storage for ``Q``, reused by every call of ``se_moments_forward``."""
        return np.empty((len(self.a), self.left.shape[1], self.left.shape[1]))

    @functools.cached_property
    def outer3(self) -> np.ndarray:
        """``3 x 1 x P x D x D``: ``αa αbᵀ``, ``αa αaᵀ``, ``αb αbᵀ`` (:func:`se_moments_batch`)."""
        al_a, al_b = self.al_a[:, :, None], self.al_b[:, :, None]
        o = [al_a * al_b.swapaxes(1, 2), al_a * al_a.swapaxes(1, 2), al_b * al_b.swapaxes(1, 2)]
        return np.stack(o)[:, None]

    @functools.cached_property
    def diag3(self) -> np.ndarray:
        """``3 x 1 x P x D x D``: ``0``, ``−½ Λa⁻¹``, ``−½ Λb⁻¹``."""
        d = [
            np.zeros_like(self.spsp),
            -0.5 * self.il_a[:, :, None] * self.eye,
            -0.5 * self.il_b[:, :, None] * self.eye,
        ]
        return np.stack(d)[:, None]

    @functools.cached_property
    def W_flat(self) -> np.ndarray:
        """``P x N² x 1``: ``W`` flattened per pair (:func:`se_moments_batch`)."""
        return self.W.numpy().reshape(len(self.a), -1, 1)

    @staticmethod
    def of(post: SEPosterior) -> Prepared:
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
        left, right = np.ones((P, N, D + 2)), np.ones((P, D + 2, N))
        return Prepared(
            a=a,
            b=b,
            ls=ls,
            ls2=ls2,
            iell2=iell2,
            il_a=il_a,
            il_b=il_b,
            sp=sp,
            spsp=sp[:, :, None] * sp[:, None, :],
            al_a=il_a / sp,
            al_b=il_b / sp,
            c0=sf2 * np.prod(ls, -1),
            ka0=log_sf2[a][:, None],
            kb0=log_sf2[b][:, None],
            eye=np.eye(D),
            W=W,
            offset=np.concatenate([diag, np.zeros(P - E)]),
            scatter=scatter,
            left=left,
            right=right,
            vx=np.ones((P, N, D + 1)),
            ux=np.ones((P - E, N, D + 1)),
        )
