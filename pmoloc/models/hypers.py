"""The GP's learned hyperparameters, :class:`Hypers`, in the log parameterisation the fit
optimises (docs/method.md)."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class Hypers:
    """Log-hyperparameters of the ``E`` GPs: ``log_ls`` (``E x D``), ``log_sf2`` and
    ``log_sn2`` (``E``; the noise variance is ``noise_floor + exp(log_sn2)``)."""

    log_ls: torch.Tensor
    log_sf2: torch.Tensor
    log_sn2: torch.Tensor

    def flat(self) -> torch.Tensor:
        """All of them as one vector ``[log_ls (row-major), log_sf2, log_sn2]``."""
        return torch.cat([self.log_ls.reshape(-1), self.log_sf2, self.log_sn2])

    @staticmethod
    def unflat(theta: torch.Tensor, E: int, D: int) -> Hypers:
        """The inverse of :meth:`flat` for ``E`` outputs and ``D`` inputs."""
        return Hypers(theta[: E * D].reshape(E, D), theta[E * D : E * D + E], theta[E * D + E :])
