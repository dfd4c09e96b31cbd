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
    """The policy's weights ``K⁻¹ y`` and their gradient on one torch thread, whatever the
    search's thread count: MKL's multi-threaded triangular solves (in the Cholesky solve's
    backward) split their right-hand sides by thread and round differently, which made the
    search's result depend on the thread count. Autograd's own formulas, run inside."""

    @staticmethod
    def forward(ctx, K, targets):  # noqa: D102
        with one_thread(), torch.enable_grad():
            Kd, td = K.detach().requires_grad_(), targets.detach().requires_grad_()
            beta, info = rbf_weights(Kd, td)
        ctx.graph = (Kd, td, beta)
        ctx.mark_non_differentiable(info)
        return beta.detach(), info

    @staticmethod
    def backward(ctx, g_beta, _g_info):  # noqa: D102
        Kd, td, beta = ctx.graph
        with one_thread():
            gK, gt = torch.autograd.grad(beta, (Kd, td), g_beta)
        return gK, gt
