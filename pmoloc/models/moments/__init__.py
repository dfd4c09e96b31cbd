"""Moment matching for PILCO (Deisenroth's thesis / TPAMI 2015; pilco-matlab V0.9), in torch.

Every function maps a Gaussian input ``N(m, S)`` to the exact first two moments of an output
plus ``C = S⁻¹ cov(input, output)``, the "inv(s) times input-output covariance" of
pilco-matlab, which is how cross-covariances are chained through :func:`propagate`. Float64,
differentiable by autograd (the policy parameters get their gradients this way instead of
pilco's hand-written ``*d.m`` derivatives).

Vocabulary as in :mod:`pmoloc.types`: ``N`` training points, ``D`` input dimensions, ``E``
outputs, ``nx`` states, ``nu`` controls. All quantities are in the normalised units of
:class:`pmoloc.models.gp.GPDynamicsModel`.

========================  ===============  ======================  ===========================
function                  module           pilco-matlab            what
========================  ===============  ======================  ===========================
:class:`SEPosterior`      ``posterior``    (``dynmodel``)          a fitted GP, as needed here
:func:`gp_moments`        ``single``       ``gp0`` / ``gp2``       SE-kernel GP at a Gaussian
                                                                   input
:func:`se_moments_batch`  ``batch``        ``gp0`` / ``gp1``       the same for ``B`` inputs
                                                                   at once, forward only (the
                                                                   receding-horizon
                                                                   controller; ``gp1``: a FITC
                                                                   posterior,
                                                                   :mod:`pmoloc.models.fitc`)
:func:`sin_moments`       ``squash``       ``gSin``                ``e · sin(z)``
:func:`sat_moments`       ``squash``       ``gSat``                ``(9 sin z + sin 3z) / 8``
:class:`RBFPolicy`        ``policy``       ``congp``               the RBF network's
                                                                   parameters (weights on one
                                                                   thread: ``weights``)
:func:`squashed_moments`  ``policy``       ``conCat(congp, ·)``    RBF network, then squashing
:func:`policy_moments`    ``policy``       (mapping)               the same in the control box
                                                                   ``[0, 1]``
:func:`propagate`         ``propagate``    ``propagate``           one step of the joint
                                                                   state–action law
:func:`saturating_cost`   ``propagate``    ``lossSat``             expected saturating cost
                                                                   (angle only)
========================  ===============  ======================  ===========================

The package exports the public names of its modules; import them from here.
"""

from pmoloc.models.moments.batch import BATCH_ELEMENTS, inv_det, se_moments_batch
from pmoloc.models.moments.policy import (
    POLICY_NOISE_VAR,
    RBFPolicy,
    policy_moments,
    squashed_moments,
)
from pmoloc.models.moments.posterior import (
    MIN_VAR,
    POLICY_VAR_JITTER,
    Prepared,
    SEPosterior,
    symmetrise,
)
from pmoloc.models.moments.propagate import propagate, saturating_cost
from pmoloc.models.moments.single import gp_moments, se_moments_backward, se_moments_forward
from pmoloc.models.moments.squash import SQUASHES, sat_moments, sin_moments, squash_point

__all__ = [
    "BATCH_ELEMENTS",
    "MIN_VAR",
    "POLICY_NOISE_VAR",
    "POLICY_VAR_JITTER",
    "SQUASHES",
    "Prepared",
    "RBFPolicy",
    "SEPosterior",
    "gp_moments",
    "inv_det",
    "policy_moments",
    "propagate",
    "sat_moments",
    "saturating_cost",
    "se_moments_backward",
    "se_moments_batch",
    "se_moments_forward",
    "sin_moments",
    "squash_point",
    "squashed_moments",
    "symmetrise",
]
