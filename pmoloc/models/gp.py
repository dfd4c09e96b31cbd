"""Gaussian-process dynamics model (paper Section II, docs/method.md).

One GP per state dimension, batched over the ``E = nx`` outputs, on the normalised input
``z = [x, u]`` (``N x D``, ``D = nx + nu``) with the normalised one-step change ``Δx`` as
target (``N x E``). Kernel: squared exponential with ARD lengthscales and an output scale;
Gaussian likelihood with a noise floor; float64 throughout. Each input and target is divided
by its physical range, so lengthscales, the noise floor, ``sigma_c`` and ``lambda`` mean the
same on every actuator.

:class:`GPDynamicsModel` ties the parts together: the options (:mod:`~pmoloc.models.options`),
the NARX inputs (:mod:`~pmoloc.models.narx`), the data budget (:mod:`~pmoloc.models.budget`),
the hyperparameter fit (:mod:`~pmoloc.models.fit`; GPyTorch's reference model in
:mod:`~pmoloc.models.reference`), the factorised posterior and its rank-one appends
(:mod:`~pmoloc.models.factor`) and the decision cache (:mod:`~pmoloc.models.decision`).
"""

from __future__ import annotations

import numpy as np
import torch

from pmoloc.errors import ModelError
from pmoloc.models.budget import DataBudget, stable_sample
from pmoloc.models.decision import DecisionCache
from pmoloc.models.factor import AppendedBlock, PosteriorFactor, extend, fold
from pmoloc.models.fit import MarginalLikelihood
from pmoloc.models.hypers import Hypers
from pmoloc.models.linalg import cholesky_inverse, exp_neg_half_, jittered_cholesky, trsm
from pmoloc.models.narx import lag_features
from pmoloc.models.options import MAX_HISTORY, GPConfig
from pmoloc.models.reference import BatchedExactGP, gpytorch_model

__all__ = ["MAX_HISTORY", "GPConfig", "GPDynamicsModel", "Hypers", "lag_features"]

_DT = torch.float64


class GPDynamicsModel:
    """Batched GP model of ``Δx`` given ``[x, u]`` in normalised units.

    Args:
        x_low, x_high: physical ranges of the state dimensions (``nx``), used to normalise
            state inputs and targets.
        u_low, u_high: physical range of the control (``nu``).
        config: options, see :class:`~pmoloc.models.options.GPConfig`.

    Attributes:
        hypers: the learned hyperparameters (``None`` before the first fit).
        objective: the last fit's objective on its hyperparameter points (its input spread,
            the curb), for inspection; it holds a ``D x N²`` work array, so a model that is
            never refitted may drop it (``None``).
        budget: the data budget's memory between fits (:class:`~pmoloc.models.budget.DataBudget`).
    """

    def __init__(
        self,
        x_low: np.ndarray,
        x_high: np.ndarray,
        u_low: np.ndarray,
        u_high: np.ndarray,
        config: GPConfig | None = None,
    ) -> None:
        self.config = config or GPConfig()
        self.x_low = np.asarray(x_low, float)
        self.x_scale = np.asarray(x_high, float) - self.x_low
        self.u_low = np.asarray(u_low, float)
        self.u_scale = np.asarray(u_high, float) - self.u_low
        if np.any(self.x_scale <= 0) or np.any(self.u_scale <= 0):
            raise ModelError("state and control ranges must have high > low")
        self.nx, self.nu = self.x_scale.size, self.u_scale.size
        self.history = k = self.config.history
        # the "state" part of the input (the current state and, with history, the lags),
        # normalised like x (states) and u (commands); the control u_t is the last column
        self.ns = self.nx + k * (self.nx + self.nu)
        self.s_low = self.x_low
        self.s_scale = self.x_scale
        if k:
            self.s_low = np.concatenate([self.x_low] + [self.x_low, self.u_low] * k)
            self.s_scale = np.concatenate([self.x_scale] + [self.x_scale, self.u_scale] * k)
        self.E, self.D = self.nx, self.ns + self.nu
        self.hypers: Hypers | None = None
        self.objective: MarginalLikelihood | None = None
        self.budget = DataBudget()
        self._factor: PosteriorFactor | None = None
        self._block: AppendedBlock | None = None
        self._decision_cache: DecisionCache | None = None
        self._K_inv = None
        self.num_points = 0
        self.last_nll = float("nan")

    @classmethod
    def for_actuator(
        cls, u_min: float, u_max: float, x_min: float, x_max: float, config: GPConfig | None = None
    ) -> GPDynamicsModel:
        """The model of an actuator's state ``[angle, pressure]`` and command ``u``: the angle
        is normalised by ``[x_min, x_max]``, the pressure and the command by ``[u_min, u_max]``."""
        return cls([x_min, u_min], [x_max, u_max], [u_min], [u_max], config)

    def spawn(self) -> GPDynamicsModel:
        """An unfitted copy with the same ranges and options, warm-started from this model's
        hyperparameters (for fitting in the background while this one keeps predicting)."""
        x_high, u_high = self.x_low + self.x_scale, self.u_low + self.u_scale
        new = GPDynamicsModel(self.x_low, x_high, self.u_low, u_high, self.config)
        new.hypers = self.hypers
        new.budget = DataBudget(self.budget.archive)
        return new

    # ----------------------------------------------------------------- normalisation
    def normalise_inputs(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``N x ns`` states (with history: the NARX states of :meth:`augment`) and
        ``N x nu`` controls -> ``N x D`` normalised inputs."""
        return np.hstack([(X - self.s_low) / self.s_scale, (U - self.u_low) / self.u_scale])

    def augment(self, X: np.ndarray, U: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """The model's "state" input of transitions in order (``N x ns``): ``X`` itself
        without history, else :func:`~pmoloc.models.narx.lag_features`."""
        return lag_features(X, U, Y, self.history)

    # ----------------------------------------------------------------- learning
    def fit(self, X: np.ndarray, U: np.ndarray, Y: np.ndarray) -> None:
        """Re-learn all hyperparameters on the data and factorise the posterior.

        Args:
            X: ``N x nx`` states, U: ``N x nu`` controls, Y: ``N x nx`` next states.
        """
        X, U, Y = (np.asarray(a, float) for a in (X, U, Y))
        shapes = f"X {X.shape}, U {U.shape}, Y {Y.shape}"
        if X.ndim != 2 or U.ndim != 2 or Y.ndim != 2:
            raise ModelError(
                f"expected 2-D arrays N x {self.nx}, N x {self.nu}, N x {self.nx}; got {shapes}"
            )
        if X.shape[1] != self.nx or Y.shape[1] != self.nx or U.shape[1] != self.nu:
            raise ModelError(
                f"expected {self.nx} state and {self.nu} control columns; got {shapes}"
            )
        if not (len(X) == len(U) == len(Y)) or len(X) < 2:
            raise ModelError(f"need >= 2 aligned samples; got {shapes}")
        if not (np.isfinite(X).all() and np.isfinite(U).all() and np.isfinite(Y).all()):
            raise ModelError("training data contain NaN or inf")
        Zn = self.normalise_inputs(self.augment(X, U, Y), U)
        keep = self.budget.select(Zn, self.config.max_points)
        if keep is not None:
            Zn, X, Y = Zn[keep], X[keep], Y[keep]
        Z = torch.as_tensor(Zn, dtype=_DT)
        T = torch.as_tensor((Y - X) / self.x_scale, dtype=_DT).T.contiguous()  # E x N
        # Hyperparameters are learned on at most ``hyper_points`` of them (a stable random
        # sample by row number), the posterior is then factorised on all.
        hp = self.config.hyper_points
        sub = None
        if hp is not None and len(Zn) > hp:
            sub = stable_sample(np.arange(len(X)) if keep is None else keep, hp)
        Zh, Th = (Z, T) if sub is None else (Z[sub], T[:, sub].contiguous())
        self.objective = MarginalLikelihood(Zh, Th, self.config)
        self.hypers, self.last_nll = self.objective.fit(self.hypers)
        self.num_points = len(Z)
        self._factorise(Z, T, reuse=sub is None)

    def to_gpytorch(self) -> BatchedExactGP:
        """The fitted model as a GPyTorch ``ExactGP`` in eval mode: the reference
        implementation (:mod:`pmoloc.models.reference`) the tests check this model's
        objective and predictions against, and a way to inspect it with GPyTorch's tools."""
        if self.hypers is None:
            raise ModelError("the model has not been fitted yet")
        with torch.no_grad():
            gp = gpytorch_model(
                self.hypers, self.train_inputs, self.train_targets, self.config.noise_floor
            )
        gp.eval()
        return gp

    # ----------------------------------------------------------------- posterior
    def _factorise(self, Z: torch.Tensor, T: torch.Tensor, reuse: bool) -> None:
        """Factorise the posterior on inputs ``Z`` and targets ``T`` and cache it: the Cholesky
        factor ``L`` of ``K + diag(sn²)`` and ``β = L⁻¹ y`` (``α`` and ``K⁻¹`` only on demand).

        Args:
            reuse: ``Z`` is the set the hyperparameters were fitted on, so the objective's
                last factorisation can be kept if it was at the optimum.
        """
        h, c = self.hypers, self.config
        cached = self.objective.last_factor if reuse and self.objective is not None else None
        if cached is not None and torch.equal(cached[0], h.flat()):
            _, L, _, Kinv, self.jitter_used = cached
        else:
            K = _gram(h, Z, c.noise_floor)
            L, self.jitter_used = jittered_cholesky(K, c.jitter, c.max_jitter)
            Kinv = None
        if self.objective is not None:
            self.objective.last_factor = None
        # Cached posterior, torch tensors: one threading runtime (torch's) on the whole hot
        # path -- mixing numpy's OpenBLAS pool with torch's OpenMP pool makes both spin-wait
        # for the same cores.
        self.lengthscales = torch.exp(h.log_ls)  # E x D
        self.signal_var = torch.exp(h.log_sf2)  # E
        self.noise_var = c.noise_floor + torch.exp(h.log_sn2)  # E
        beta = torch.linalg.solve_triangular(L, T.unsqueeze(-1), upper=False)  # E x N x 1
        self._factor = PosteriorFactor(
            Z, T, L, beta, self.lengthscales, self.signal_var, self.noise_var
        )
        self._K_inv, self._alpha = Kinv, None
        self._block = None  # points appended since the fit, see append()
        self._decision_cache = None  # see decisions

    @property
    def factor(self) -> PosteriorFactor:
        """The factorisation of the last fit (or fold), without the points appended since
        (those are :attr:`block`)."""
        if self._factor is None:
            raise ModelError("the model has not been fitted yet")
        return self._factor

    @property
    def block(self) -> AppendedBlock | None:
        """The points appended since the last fit or fold (``None``: none)."""
        return self._block

    # The posterior as arrays (PILCO's moment matching, inspection). Points appended since
    # the last fit are first folded into the factor.
    @property
    def train_inputs(self) -> torch.Tensor:
        """``N x D`` normalised inputs of the posterior."""
        self._fold()
        return self.factor.Z

    @property
    def train_targets(self) -> torch.Tensor:
        """``E x N`` normalised targets of the posterior."""
        self._fold()
        return self.factor.T

    @property
    def chol(self) -> torch.Tensor:
        """``E x N x N`` lower Cholesky factor of ``K + diag(sn²)``."""
        self._fold()
        return self.factor.L

    @property
    def alpha(self) -> torch.Tensor:
        """``E x N`` weights ``α = (K + diag(sn²))⁻¹ y``."""
        self._fold()
        if self._alpha is None:
            f = self.factor
            self._alpha = torch.linalg.solve_triangular(f.L.mT, f.beta, upper=True)[..., 0]
        return self._alpha

    @property
    def K_inv(self) -> torch.Tensor:
        """``(K + diag(sn²))⁻¹``, ``E x N x N`` (computed from the factor on first use; the
        decision path needs only ``L``)."""
        if self.hypers is None:
            raise ModelError("the model has not been fitted yet")
        self._fold()
        if self._K_inv is None:
            self._K_inv = cholesky_inverse(self.factor.L)
        return self._K_inv

    # ----------------------------------------------------------------- online updates
    def append(self, x: np.ndarray, u: np.ndarray, y: np.ndarray) -> bool:
        """Add one transition to the posterior without re-learning (a rank-one update).

        ``x`` is the model's state input (``ns``: with history, the NARX state
        ``[x_t, x_{t-1}, u_{t-1}, …]``; its first ``nx`` entries are ``x_t``).

        The Cholesky factor of the fit stays untouched; the appended points form a block,
        ``chol(K_all) = [[L, 0], [Wᵀ, S]]`` with ``W = L⁻¹ K(Z, Z_new)`` (``N x k``) and the
        Schur factor ``S`` (``k x k``), extended by one row per point in ``O(N² + N k)``
        (:func:`~pmoloc.models.factor.extend`). Predictions then equal those of a
        factorisation on all points at the same hyperparameters (to rounding). The next
        :meth:`fit` starts afresh.

        Returns:
            ``False`` if the point was not added (non-finite, or numerically redundant).
        """
        if self.hypers is None:
            raise ModelError("the model has not been fitted yet")
        x, u, y = (np.asarray(a, float).reshape(-1) for a in (x, u, y))
        if x.size != self.ns:
            raise ModelError(self._state_size_message(x.size))
        if not (np.isfinite(x).all() and np.isfinite(u).all() and np.isfinite(y).all()):
            return False
        z = torch.as_tensor(self.normalise_inputs(x[None], u[None]), dtype=_DT)  # 1 x D
        t = torch.as_tensor((y - x[: self.nx]) / self.x_scale, dtype=_DT)  # E
        block = extend(self.factor, self._block, z, t)
        if block is None:
            return False  # rounding would dominate; the next fit takes it
        self._block = block
        self.num_points += 1
        return True

    def _fold(self) -> None:
        """Merge the appended block into the factor (``O(N²)`` copy), for array access."""
        if self._block is None:
            return
        self._factor = fold(self.factor, self._block)
        self._K_inv = self._alpha = self._block = None
        self._decision_cache = None

    def predict_normalised(
        self, Z: np.ndarray, outputs: tuple[int, ...] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Predictive mean and variance (noise included) of the normalised ``Δx``.

        Args:
            Z: ``M x D`` normalised inputs.
            outputs: which outputs to compute (default all ``E``).

        Returns:
            ``M x len(outputs)`` means and variances.
        """
        if self.hypers is None:
            raise ModelError("the model has not been fitted yet")
        outputs = tuple(range(self.E)) if outputs is None else outputs
        Zt = torch.as_tensor(Z, dtype=_DT)
        f, blk = self.factor, self._block
        mean = np.empty((len(Zt), len(outputs)))
        var = np.empty_like(mean)
        for j, e in enumerate(outputs):
            V1 = trsm(f.L[e], f.kernel(Zt, e).numpy().T)  # N x M
            mu, quad = V1.T @ f.beta[e, :, 0].numpy(), np.einsum("ij,ij->j", V1, V1)
            if blk is not None:
                ks2 = f.kernel(Zt, e, blk.Z).numpy()
                dm, dq = blk.terms(e, ks2, blk.W[e].numpy().T @ V1)
                mu, quad = mu + dm, quad + dq
            mean[:, j] = mu
            var[:, j] = np.maximum(float(self.signal_var[e]) - quad, 0.0) + float(self.noise_var[e])
        return mean, var

    def kernel(self, Z: torch.Tensor, e: int, Ztr: torch.Tensor | None = None) -> torch.Tensor:
        """Cross-covariance ``k(Z, Ztr)`` of output ``e``, ``M x N`` (default ``Ztr``: the
        fitted points)."""
        return self.factor.kernel(Z, e, Ztr)

    def predict(
        self, x: np.ndarray, U: np.ndarray, outputs: tuple[int, ...] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distribution of the next state in physical units.

        Args:
            x: ``(ns,)`` current state, or ``M x ns`` states: without history ``ns = nx``;
                with history ``k`` the NARX state ``[x_t, x_{t-1}, u_{t-1}, …, u_{t-k}]``
                (see :meth:`augment`).
            U: ``M x nu`` candidate controls.
            outputs: state dimensions to predict (default all).

        Returns:
            ``M x len(outputs)`` mean next state and its variance (physical units).
        """
        U = np.asarray(U, float).reshape(-1, self.nu)
        x = np.asarray(x, float)
        outputs = tuple(range(self.E)) if outputs is None else outputs
        if x.shape[-1] != self.ns:
            raise ModelError(self._state_size_message(x.shape[-1]))
        if x.ndim == 1:
            m, v = self.predict_at_state(x, U, outputs)
            X = x[None, :]
        else:
            X = np.broadcast_to(x, (len(U), self.ns))
            m, v = self.predict_normalised(self.normalise_inputs(X, U), outputs)
        scale = self.x_scale[list(outputs)]
        return X[:, list(outputs)] + m * scale, v * scale**2

    def _state_size_message(self, n: int) -> str:
        if self.history:
            return (
                f"this model has history {self.history}: its state input has {self.ns} values "
                f"[x_t, x_t-1, u_t-1, ...] (GPDynamicsModel.augment), got {n}"
            )
        return f"expected a state of {self.ns} values, got {n}"

    @property
    def decisions(self) -> DecisionCache:
        """The decision cache of the current factor (built on first use, see
        :mod:`pmoloc.models.decision`)."""
        if self.hypers is None or self._factor is None:
            raise ModelError("the model has not been fitted yet")
        if self._decision_cache is None:
            self._decision_cache = DecisionCache(self)
        return self._decision_cache

    def prepare_candidates(
        self, U: np.ndarray | None = None, outputs: tuple[int, ...] | None = None
    ) -> None:
        """Build the decision cache's control expansions now -- right after a fit, so that
        no decision pays for them -- and, for a fixed candidate array ``U`` (``M x nu``, the
        grid), its basis. ``U=None``: candidates drawn anew each decision."""
        outputs = tuple(range(self.E)) if outputs is None else outputs
        self.decisions.prepare(outputs, U)

    def predict_at_state(
        self, x: np.ndarray, U: np.ndarray, outputs: tuple[int, ...]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Normalised ``Δx`` mean and variance for one state ``x`` (``(nx,)``) and ``M``
        controls ``U`` (``M x nu``), ``M x len(outputs)`` each, through the decision cache:
        the kernel factorises, ``k([x, u], z_i) = sf² a_i(x) b_i(u)``, and ``b`` is expanded
        once per fit (a Chebyshev series compressed to rank ``r`` ~ 10-30, error below
        1e-14), so a decision costs one triangular solve with ``r`` right-hand sides for any
        candidates, fixed or drawn anew (:mod:`pmoloc.models.decision`). Points appended
        since the fit (:meth:`append`) enter through their ``M x k`` block.
        """
        return self.decisions.predict(x, U, outputs)


def _gram(h: Hypers, Z: torch.Tensor, noise_floor: float) -> torch.Tensor:
    """``K + diag(sn²)`` (``E x N x N``) on inputs ``Z``; squared distances by
    ``|a|² + |b|² − 2 a·b`` (one matrix product; rounding ~1e-16, clamped at 0)."""
    A = Z.unsqueeze(0) * torch.exp(-h.log_ls).unsqueeze(1)  # E x N x D, scaled inputs
    sq = (A * A).sum(-1)
    K = (A @ A.mT).mul_(-2.0).add_(sq.unsqueeze(-1)).add_(sq.unsqueeze(-2)).clamp_min_(0.0)
    K.diagonal(dim1=-2, dim2=-1).zero_()
    exp_neg_half_(K)
    K.mul_(torch.exp(h.log_sf2)[:, None, None])
    K.diagonal(dim1=-2, dim2=-1).add_((noise_floor + torch.exp(h.log_sn2))[:, None])
    return K
