"""The GP dynamics model as a GPyTorch ``ExactGP``: the reference implementation.

:class:`BatchedExactGP` defines the model (``E`` independent SE-ARD GPs with a Gaussian
likelihood); ``trainer="gpytorch"`` fits the hyperparameters through it, and
:meth:`~pmoloc.models.gp.GPDynamicsModel.to_gpytorch` hands a fitted model over to GPyTorch,
which the tests use to check the analytic objective and the cached posterior against.
"""

from __future__ import annotations

import gpytorch
import torch

from pmoloc.models.hypers import Hypers

_DT = torch.float64


class BatchedExactGP(gpytorch.models.ExactGP):
    """``E`` independent SE-ARD GPs as one batched GPyTorch model.

    Args:
        train_z: ``E x N x D`` inputs (the same inputs expanded over the batch).
        train_y: ``E x N`` targets.
        likelihood: a batched ``GaussianLikelihood``.
    """

    def __init__(self, train_z: torch.Tensor, train_y: torch.Tensor, likelihood) -> None:
        super().__init__(train_z, train_y, likelihood)
        batch = torch.Size([train_y.shape[0]])
        dims = train_z.shape[-1]
        self.mean_module = gpytorch.means.ZeroMean(batch_shape=batch)
        self.covar_module = gpytorch.kernels.ScaleKernel(
            gpytorch.kernels.RBFKernel(ard_num_dims=dims, batch_shape=batch), batch_shape=batch
        )

    def forward(self, z: torch.Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(z), self.covar_module(z))


def gpytorch_model(
    h: Hypers, Z: torch.Tensor, T: torch.Tensor, noise_floor: float
) -> BatchedExactGP:
    """A GPyTorch model on inputs ``Z`` (``N x D``) and targets ``T`` (``E x N``) carrying
    hyperparameters ``h`` as differentiable tensors (autograd reaches ``h`` through it); the
    noise variance is ``noise_floor + exp(log_sn2)``, as in the analytic model."""
    E, D = h.log_ls.shape
    lik = gpytorch.likelihoods.GaussianLikelihood(
        batch_shape=torch.Size([E]),
        noise_constraint=gpytorch.constraints.GreaterThan(0.0),
    )
    Zb = Z.unsqueeze(0).expand(E, *Z.shape)
    gp = BatchedExactGP(Zb, T, lik).to(_DT)  # float64 whatever torch's default dtype
    # Replace the raw parameters by functions of theta so autograd reaches theta.
    # The constraints' transforms are softplus; set raw values through the inverse.
    ls = torch.exp(h.log_ls).reshape(E, 1, D)
    sf2 = torch.exp(h.log_sf2)
    sn2 = noise_floor + torch.exp(h.log_sn2)
    del gp.covar_module.base_kernel.raw_lengthscale
    del gp.covar_module.raw_outputscale
    del lik.noise_covar.raw_noise
    scale, base = gp.covar_module, gp.covar_module.base_kernel
    base.raw_lengthscale = base.raw_lengthscale_constraint.inverse_transform(ls)
    scale.raw_outputscale = scale.raw_outputscale_constraint.inverse_transform(sf2)
    lik.noise_covar.raw_noise = lik.noise_covar.raw_noise_constraint.inverse_transform(
        sn2.reshape(E, 1)
    )
    return gp
