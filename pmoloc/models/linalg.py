"""Dense linear algebra the GP models share: a Cholesky factorisation that adds jitter only
when it must, the inverse from a factor, a triangular solve, and the in-place ``exp(−d/2)``
of the SE kernel. Float64 torch tensors throughout (docs/method.md)."""

from __future__ import annotations

import numpy as np
import torch
from scipy.linalg.lapack import dpotri

from pmoloc.errors import ModelError

_DT = torch.float64


def jittered_cholesky(
    K: torch.Tensor, jitter: float, max_jitter: float
) -> tuple[torch.Tensor, float]:
    """Cholesky factor of a batch of SPD matrices and the jitter it took; on failure, add
    ``jitter`` to the diagonal and raise it tenfold until it succeeds (so a well-posed ``K``
    is factorised exactly, with jitter 0).

    Raises:
        ModelError: not positive definite even with ``max_jitter``.
    """
    L, info = torch.linalg.cholesky_ex(K)
    if not bool(info.any()):
        return L, 0.0
    eye = torch.eye(K.shape[-1], dtype=_DT)
    j = jitter
    while True:
        L, info = torch.linalg.cholesky_ex(K + j * eye)
        if not bool(info.any()):
            return L, j
        j *= 10.0
        if j > max_jitter:
            raise ModelError(
                f"Gram matrix not positive definite even with jitter {max_jitter:g} "
                f"(N = {K.shape[-1]}); the data contain non-finite values or the "
                "hyperparameters collapsed"
            )


def cholesky_inverse(L: torch.Tensor) -> torch.Tensor:
    """``(L Lᵀ)⁻¹`` for a batch of lower Cholesky factors (``E x N x N``), by LAPACK's
    ``potri``: the same arithmetic as ``torch.cholesky_inverse``, and 2-5x faster on CPUs
    where torch's MKL serves that call slowly."""
    out = torch.empty_like(L)
    for e in range(L.shape[0]):
        # L in C order is Lᵀ (the upper factor) in Fortran order: LAPACK reads it without a copy
        inv, info = dpotri(L[e].numpy().T, lower=0)
        if info != 0:
            raise ModelError(f"inverting the Gram matrix failed (LAPACK potri info {info})")
        low = torch.from_numpy(inv.T)  # the lower triangle holds the inverse
        out[e] = low.tril() + low.tril(-1).mT
    return out


def trsm(L: torch.Tensor, B: np.ndarray) -> np.ndarray:
    """``L⁻¹ B`` for a lower-triangular tensor ``L`` (``N x N``) and an ``N x m`` array ``B``,
    as an array (torch's triangular solve: OpenBLAS's through scipy is 3x slower on a
    C-ordered factor)."""
    return torch.linalg.solve_triangular(L, torch.from_numpy(B), upper=False).numpy()


def exp_neg_half_(d: torch.Tensor) -> torch.Tensor:
    """``d ← exp(−d / 2)`` in place, through numpy (its vectorised float64 ``exp`` is several
    times torch's; elementwise, so no BLAS thread pool is involved)."""
    a = d.numpy()
    np.multiply(a, -0.5, out=a)
    np.exp(a, out=a)
    return d
