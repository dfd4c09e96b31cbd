"""The RBF policy's weights ``K⁻¹ y`` computed on one torch thread, forward and backward,
so that a policy search gives the same result whatever torch's thread count."""

from __future__ import annotations

import contextlib

import torch


@contextlib.contextmanager
def one_thread():
    """Run the block on one torch thread, then restore the setting."""
    before = torch.get_num_threads()
    if before != 1:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


def rbf_weights(K: torch.Tensor, targets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``K⁻¹ targets`` by a Cholesky solve, and the factorisation's ``info`` (non-zero: ``K``
    is not positive definite)."""
    L, info = torch.linalg.cholesky_ex(K)
    return torch.cholesky_solve(targets, L), info


class OneThreadWeights(torch.autograd.Function):
    """The policy's weights ``β = K⁻¹ y`` and their gradient on one torch thread, whatever the
    search's thread count: MKL's multi-threaded triangular solves split their right-hand sides
    by thread and round differently, which made the search's result depend on the thread
    count. The gradient is the closed form (no autograd graph through the factorisation):
    ``ȳ = K⁻¹ β̄`` (one more solve with the saved Cholesky factor) and
    ``K̄ = −½ (ȳ βᵀ + β ȳᵀ)`` (``K`` symmetric; autograd's formulas give the same
    symmetrised gradient through ``cholesky`` and ``cholesky_solve``)."""

    @staticmethod
    def forward(ctx, K, targets):  # noqa: D102
        with one_thread():
            L, info = torch.linalg.cholesky_ex(K.detach())
            beta = torch.cholesky_solve(targets.detach(), L)
        ctx.save_for_backward(L, beta)
        ctx.mark_non_differentiable(info)
        return beta, info

    @staticmethod
    def backward(ctx, g_beta, _g_info):  # noqa: D102
        L, beta = ctx.saved_tensors
        with one_thread():
            gt = torch.cholesky_solve(g_beta, L)
        gK = gt @ beta.T
        return -0.5 * (gK + gK.T), gt
