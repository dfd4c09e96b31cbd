"""Receding-horizon PMOLOC: the paper's future work (Section VI-C).

The same GP, saturating cost and virtual action as :mod:`pmoloc.controllers.pmoloc`; the
decision optimises a sequence of ``H`` pressures instead of one,

    J(u_0 … u_{H−1}) = Σ_h E[C(x_{t+h+1}; r_{t+h})] + ρ Σ_h (Δu_h / (u_max − u_min))²,

applies ``u_0`` (plus the virtual action) and keeps the sequence, shifted by one step, as the
next decision's warm start. The predictions over the horizon (``propagation``: moment
matching, the mean trajectory or particles) and the sequence search (``search``: CEM, MPPI or
shooting) are described in docs/beyond-the-paper.md. The search ranks sequences by an exact
monotone transform of ``J`` that does not saturate (:meth:`PmolocMpcController.evaluate_ranked`),
so far-off sequences stay ordered; at ``H = 1`` the decision is PMOLOC's, decision for
decision.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from pmoloc import seeding
from pmoloc._moved import forward
from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController, best_index
from pmoloc.errors import ConfigError
from pmoloc.models.gp_step import GPStep
from pmoloc.types import ANGLE, PRESSURE

if TYPE_CHECKING:
    import torch

SEARCHES = ("cem", "mppi", "shooting")
PROPAGATIONS = ("mm", "mean", "particles")
MAX_HORIZON = 50  #: the longest horizon accepted (5 s at 10 Hz)


@dataclass(frozen=True)
class MpcConfig(PmolocConfig):
    """Options of :class:`PmolocMpcController`: PMOLOC's (:class:`PmolocConfig`) and

    Attributes:
        horizon: ``H``, decision steps optimised (1 = PMOLOC).
        search: ``"cem"``, ``"mppi"`` or ``"shooting"`` (docs/beyond-the-paper.md).
        samples: sequences drawn per search iteration (CEM, MPPI).
        iterations: search iterations (CEM, MPPI).
        elites: the best sequences a CEM iteration refits to.
        init_std: the sampling spread of the first iteration, normalised control units.
        min_std: CEM's smallest spread (it stops collapsing there).
        temperature: MPPI's temperature, in units of the cost (a sum of ``H`` terms ≤ 1).
        move_rate: the largest ``|u_{h+1} − u_h|`` within a sequence, kPa per step
            (``None``: unbounded).
        move_penalty: ``ρ``, weight of the squared normalised moves (the first move counts
            from the last command).
        propagation: ``"mm"``, ``"mean"`` or ``"particles"``.
        particles: ``P``, trajectories per sequence (``propagation: particles``).
        preview: use the reference's future values over the horizon (else the current target
            is held for the whole horizon).
        input_uncertainty: the measured state enters the first prediction as a Gaussian.
        input_noise_angle, input_noise_pressure: its variances, deg² and kPa² (``None``: the
            GP's learned noise variance of that output).
        inducing: ``None``: moment matching through the exact GP; ``m``: through its FITC
            approximation on ``m`` inducing inputs (:mod:`pmoloc.models.fitc`, pilco-matlab's
            ``gp1``), when the data outnumber them: ``m²`` instead of ``N²`` per step.
    """

    horizon: int = 5
    search: str = "cem"
    samples: int = 64
    iterations: int = 3
    elites: int = 8
    init_std: float = 0.2
    min_std: float = 0.01
    temperature: float = 0.05
    move_rate: float | None = None
    move_penalty: float = 0.0
    propagation: str = "mean"
    particles: int = 16
    preview: bool = True
    input_uncertainty: bool = False
    input_noise_angle: float | None = None
    input_noise_pressure: float | None = None
    inducing: int | None = None

    def __post_init__(self) -> None:
        super().__post_init__()

        def positive_int(key: str, value: Any, low: int = 1, high: int | None = None) -> None:
            ok = isinstance(value, int) and not isinstance(value, bool) and value >= low
            if not ok or (high is not None and value > high):
                bound = f"an integer in [{low}, {high}]" if high else f"an integer >= {low}"
                raise ConfigError(f"controller.{key}", f"expected {bound}, got {value!r}")

        positive_int("horizon", self.horizon, 1, MAX_HORIZON)
        positive_int("samples", self.samples, 2)
        positive_int("iterations", self.iterations, 1)
        positive_int("elites", self.elites, 1, self.samples)
        positive_int("particles", self.particles, 1)
        if self.inducing is not None:
            positive_int("inducing", self.inducing, 2)
        if self.search not in SEARCHES:
            raise ConfigError(
                "controller.search", f"expected one of {SEARCHES}, got {self.search!r}"
            )
        if self.propagation not in PROPAGATIONS:
            raise ConfigError(
                "controller.propagation",
                f"expected one of {PROPAGATIONS}, got {self.propagation!r}",
            )
        for key in ("init_std", "min_std", "temperature"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"controller.{key}", f"must be > 0, got {getattr(self, key)}")
        if not self.move_penalty >= 0:
            raise ConfigError("controller.move_penalty", f"must be >= 0, got {self.move_penalty}")
        for key in ("move_rate", "input_noise_angle", "input_noise_pressure"):
            value = getattr(self, key)
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if value is not None and not (number and value > 0):
                raise ConfigError(f"controller.{key}", f"must be null or > 0, got {value!r}")


class PmolocMpcController(PmolocController):
    """Receding-horizon PMOLOC (see the module docstring and docs/beyond-the-paper.md).

    Args:
        config: the options.
        model_config: GP options.
        name: the name shown in logs.
    """

    def __init__(self, config: MpcConfig, model_config=None, name: str = "pmoloc_mpc") -> None:
        super().__init__(config, model_config, name)
        self._search_rng = seeding.rng(config.seed, "search")
        self._plan: np.ndarray | None = None  # the last optimal sequence (kPa)
        self._reference: np.ndarray | None = None
        self._k = 0  # steps into the iteration's reference
        self._decisions = 0  # decisions made (seeds the particles' draws)
        self._last_u: float | None = None
        self._posterior = None  # (model, size, arrays) for moment matching
        self._inducing = None  # (model, inducing inputs) for sparse moment matching
        self._gp_step = GPStep()  # the mean trajectory's and the particles' GP step

    # ------------------------------------------------------------------ Controller protocol
    def learn(self, X: np.ndarray, U: np.ndarray, Y: np.ndarray) -> None:
        """As PMOLOC, and the pressure output's control expansion prepared too (``H > 1``),
        and a sparse model's inducing inputs fitted."""
        super().learn(X, U, Y)
        c = self.config
        if c.horizon > 1 or c.input_uncertainty:
            self.model.prepare_candidates(None, outputs=(PRESSURE,))
        if c.inducing is not None and (c.input_uncertainty or c.propagation == "mm"):
            self._moments_posterior()  # the inducing inputs fitted now, not in a decision

    def begin_iteration(self, reference: np.ndarray) -> None:
        """Remember the iteration's reference (the horizon's future targets)."""
        self._reference = np.asarray(reference, float).reshape(-1)
        self._k = 0

    def act(self, x: np.ndarray, r: float):
        """PMOLOC's ``act`` with the sequence search's first move as ``u_opt``."""
        d = super().act(x, r)
        self._k += 1
        self._decisions += 1
        self._last_u = d.u
        return d

    @property
    def plan(self) -> np.ndarray | None:
        """The last decision's best sequence (``H``, kPa; a copy), ``None`` before the first."""
        return None if self._plan is None else self._plan.copy()

    @property
    def inducing_inputs(self) -> torch.Tensor | None:
        """The current model's inducing inputs (``m x D``, normalised; ``None``: none fitted)."""
        cached = self._inducing
        return cached[1] if cached is not None and cached[0] is self.model else None

    # ------------------------------------------------------------------ the decision
    def targets(self, r: float) -> np.ndarray:
        """The ``H`` target angles of the next decision: the reference from now on (its last
        value past its end), or ``r`` held when there is no preview."""
        H, ref, k = self.config.horizon, self._reference, self._k
        if not self.config.preview or ref is None or k >= len(ref) or ref[k] != r:
            return np.full(H, float(r))
        return ref[np.minimum(np.arange(k, k + H), len(ref) - 1)]

    def optimal_action(self, x: np.ndarray, r: float) -> tuple[float, float]:
        """The first move of the best sequence and that sequence's cost ``J``."""
        c = self.config
        x = np.asarray(x, float)
        targets = self.targets(r)
        first = self.candidates()[:, None]  # PMOLOC's M candidates, held over the horizon
        if c.horizon == 1:
            U = first
        else:
            _, rank1, viol1 = self.evaluate_ranked(x, first[:, :1], targets[:1])
            u1 = float(first[best_index(rank1, viol1), 0])
            U = np.repeat(first, c.horizon, axis=1) if c.search == "shooting" else None
            U, J, rank, viol = self._search(x, targets, u1, U)
            # the move that is applied, polished given the best tail: the `elites` candidates
            # with the best one-step costs as first moves
            tail = U[best_index(rank, viol), 1:]
            top = first[np.lexsort((rank1, viol1 > 0))[: c.elites]]
            P = self._bounded(np.hstack([top, np.broadcast_to(tail, (len(top), len(tail)))]))
            JP, rankP, violP = self.evaluate_ranked(x, P, targets)
            pooled = zip((U, J, rank, viol), (P, JP, rankP, violP), strict=True)
            return self._finish(*(np.concatenate(pair) for pair in pooled))
        return self._finish(U, *self.evaluate_ranked(x, U, targets))

    def _finish(
        self, U: np.ndarray, J: np.ndarray, rank: np.ndarray, viol: np.ndarray
    ) -> tuple[float, float]:
        best = best_index(rank, viol)
        self._plan = U[best].copy()
        return float(U[best, 0]), float(J[best])

    def _search(
        self, x: np.ndarray, targets: np.ndarray, u1: float, shooting: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every sequence the search evaluated (``K x H``, kPa), their costs, ranks and
        violations."""
        c = self.config
        H, lo, span = c.horizon, c.u_min, self._u_scale
        seeds = [np.full(H, u1)]
        if self._plan is not None:
            seeds.append(np.append(self._plan[1:], self._plan[-1]))  # the warm start
        seeds = np.array(seeds)
        if shooting is not None:
            U = self._bounded(np.vstack([seeds, shooting]))
            return (U, *self.evaluate_ranked(x, U, targets))
        mean = (seeds[-1] - lo) / span
        std = np.full(H, c.init_std)
        pool_U, pool_J, pool_r, pool_v = [], [], [], []
        for it in range(c.iterations):
            S = np.clip(mean + std * self._search_rng.standard_normal((c.samples, H)), 0.0, 1.0)
            U = lo + span * S
            if it == 0:
                U = np.vstack([seeds, U])
            U = self._bounded(U)
            J, rank, viol = self.evaluate_ranked(x, U, targets)
            pool_U.append(U), pool_J.append(J), pool_r.append(rank), pool_v.append(viol)
            S = (U - lo) / span
            if c.search == "cem":
                elite = np.lexsort((rank, viol > 0))[: c.elites]
                mean, std = S[elite].mean(0), np.maximum(S[elite].std(0), c.min_std)
            else:  # mppi: a softmin of J itself (its weights are J's differences), fixed
                # spread; infeasible sequences weigh ~0
                score = J + 1e3 * (viol > 0) + viol / self._x_scale
                w = np.exp(-(score - score.min()) / c.temperature)
                mean = (w[:, None] * S).sum(0) / w.sum()
        return tuple(np.concatenate(pool) for pool in (pool_U, pool_J, pool_r, pool_v))

    def _bounded(self, U: np.ndarray) -> np.ndarray:
        """``U`` within the control bounds and the move-rate bound (kPa)."""
        c = self.config
        U = np.clip(U, c.u_min, c.u_max)
        if c.move_rate is not None:
            for h in range(1, U.shape[1]):
                U[:, h] = np.clip(U[:, h], U[:, h - 1] - c.move_rate, U[:, h - 1] + c.move_rate)
        return U

    # ------------------------------------------------------------------ predictions
    def evaluate(
        self, x: np.ndarray, U: np.ndarray, targets: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Costs ``J`` and bound violations (deg, summed over the horizon) of sequences
        ``U`` (``B x H``, kPa) from state ``x``, ``B`` each."""
        J, _, viol = self.evaluate_ranked(x, U, targets)
        return J, viol

    def evaluate_ranked(
        self, x: np.ndarray, U: np.ndarray, targets: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Costs ``J``, ranks (an exact monotone transform of ``J``, ordered where ``J``'s
        terms round to ties: docs/beyond-the-paper.md) and violations of sequences ``U``.
        Saturating cost: ``J = H − S + P``, ``S = Σ_h e^(−q_h)`` (``q_h``: PMOLOC's rank;
        particles averaged per step); rank ``−log S`` (``q`` at ``H = 1``) without a move
        penalty, ``P − S`` with one. Quadratic cost: rank ``J``."""
        c = self.config
        B, H = U.shape
        penalty = np.zeros(B)
        if c.move_penalty > 0:
            prev = np.full((B, 1), U[0, 0] if self._last_u is None else self._last_u)
            moves = np.diff(np.hstack([prev, U]), axis=1) / self._u_scale
            penalty = c.move_penalty * (moves**2).sum(1)
        J = penalty.copy()
        viol = np.zeros(B)
        saturating = c.cost == "saturating"
        neg_q = []  # −q of every step (B, or B x P for particles)
        outputs = (ANGLE,) if H == 1 and not c.input_uncertainty else (ANGLE, PRESSURE)
        for h, (mu, s2) in enumerate(self.predict_trajectory(x, U, outputs)):
            args = self._cost_args(mu, s2, targets[h])
            cost = self._cost(*args)
            if cost.ndim == 2:
                J += cost.mean(1)
                viol += self.bound_violation(mu.mean(1))
            else:
                J += cost
                viol += self.bound_violation(mu)
            if saturating:
                neg_q.append(-self._rank(*args).reshape(B, -1))
        if not saturating:
            return J, J.copy(), viol
        A = np.concatenate(neg_q, axis=1)  # B x (H·P)
        per_step = A.shape[1] // H  # particles per step (1 without)
        if c.move_penalty > 0:
            S = np.exp(A).sum(1) / per_step
            return J, penalty - S, viol
        top = A.max(1)
        # −log S = −(max + log Σ e^(A − max)) + log P; one term: exactly q
        rank = -(top + np.log(np.exp(A - top[:, None]).sum(1)))
        if per_step > 1:
            rank += np.log(per_step)
        return J, rank, viol

    def predict_trajectory(self, x: np.ndarray, U: np.ndarray, outputs: tuple[int, ...]):
        """Yield the predicted angle ``(mean, var)`` (deg, deg²) of each step of sequences ``U``
        (``B x H``, kPa) from state ``x``, ``B`` each (``B x P`` for particles); ``outputs``:
        the GP outputs of the first step (``(ANGLE,)`` suffices at ``H = 1``)."""
        c = self.config
        B, H = U.shape
        model = self.model
        if c.input_uncertainty:
            Sx = np.broadcast_to(self._input_cov(), (B, 2, 2))
            m, S = self._mm_step(np.broadcast_to(x, (B, 2)), Sx, U[:, 0])
        else:
            mean, var = model.predict(x, U[:, :1], outputs=outputs)
            if len(outputs) == 1:
                yield mean[:, 0], var[:, 0]
                return
            m, S = mean, var[:, :, None] * np.eye(2)
        if c.propagation == "particles":
            rng = seeding.rng(c.seed, "particles", self._decisions)
            eps = rng.standard_normal((H, c.particles, 2))
            S = S + 1e-12 * np.eye(2)  # (diagonal without input uncertainty)
            P = m[:, None, :] + eps[0] @ np.linalg.cholesky(S).transpose(0, 2, 1)  # B x P x 2
            yield (
                np.repeat(m[:, None, ANGLE], c.particles, 1),
                np.repeat(S[:, None, ANGLE, ANGLE], c.particles, 1),
            )
            for h in range(1, H):
                # both outputs' variances: the next particle is drawn in both
                mean, var = self._gp_step(
                    model, P.reshape(-1, 2), np.repeat(U[:, h], c.particles), (ANGLE, PRESSURE)
                )
                mean, var = mean.reshape(B, -1, 2), var.reshape(B, -1, 2)
                yield mean[..., ANGLE], var[..., ANGLE]
                P = mean + np.sqrt(var) * eps[h]
            return
        yield m[:, ANGLE], S[:, ANGLE, ANGLE]
        if c.propagation == "mm":
            yield from self._mm_rollout(m, S, U[:, 1:])
            return
        for h in range(1, H):  # the mean trajectory: only the angle needs a variance
            m, var = self._gp_step(model, m, U[:, h], (ANGLE,))
            yield m[:, ANGLE], var[:, 0]

    def _input_cov(self) -> np.ndarray:
        """``Σ_in`` (deg², kPa²): configured, or the GP's learned noise variances."""
        c = self.config
        learned = self.model.noise_var.numpy() * self.model.x_scale**2
        return np.diag([
            learned[ANGLE] if c.input_noise_angle is None else c.input_noise_angle,
            learned[PRESSURE] if c.input_noise_pressure is None else c.input_noise_pressure,
        ])  # fmt: skip

    def _mm_step(
        self, m: np.ndarray, S: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """One moment-matched step for ``B`` Gaussian states ``N(m_b, S_b)`` (deg/kPa,
        ``B x 2``, ``B x 2 x 2``) under commands ``u`` (``B``): the next state's mean and
        covariance (see :meth:`_mm_rollout`)."""
        model = self.model
        scale = model.x_scale
        outer = scale[:, None] * scale
        z, Sz = self._normalised(m, S, u)
        self._moments_step(z, Sz)
        return model.x_low + scale * z[:, :2], Sz[:, :2, :2] * outer

    def _mm_rollout(self, m: np.ndarray, S: np.ndarray, U: np.ndarray):
        """Moment matching from states ``N(m_b, S_b)`` (deg/kPa) under the commands ``U``
        (``B x H'``): yield each step's angle ``(mean, var)`` (deg, deg²). The state is carried
        in the GP's normalised units; each step is :meth:`_moments_step`."""
        model = self.model
        z, Sz = self._normalised(m, S, U[:, 0])
        un = (U - model.u_low[0]) / model.u_scale[0]
        low, scale = model.x_low[ANGLE], model.x_scale[ANGLE]
        for h in range(U.shape[1]):
            z[:, 2] = un[:, h]
            self._moments_step(z, Sz)
            yield low + scale * z[:, ANGLE], Sz[:, ANGLE, ANGLE] * scale**2

    def _normalised(self, m: np.ndarray, S: np.ndarray, u: np.ndarray):
        """The GP input ``z = [x, u]`` (``B x 3``) and its covariance (``B x 3 x 3``, the
        command known) in normalised units."""
        model = self.model
        scale = model.x_scale
        z = np.empty((len(m), 3))
        z[:, :2] = (m - model.x_low) / scale
        z[:, 2] = (u - model.u_low[0]) / model.u_scale[0]
        Sz = np.zeros((len(m), 3, 3))
        Sz[:, :2, :2] = S / (scale[:, None] * scale)
        return z, Sz

    def _moments_step(self, z: np.ndarray, Sz: np.ndarray) -> None:
        """One moment-matched step, in place: the state part of ``z``, ``Sz`` (normalised)
        becomes the next state's mean and covariance, observation noise included (the next
        decision's input is measured). All ``B`` states in one
        :func:`~pmoloc.models.moments.se_moments_batch`; the state changes by
        ``Δ ~ N(M, V)`` with ``cov(x, Δ) = Σ_x C`` (the command is known)."""
        from pmoloc.models.moments import se_moments_batch

        M, V, C = se_moments_batch(z, Sz, *self._moments_posterior())
        Sx = Sz[:, :2, :2]
        q = Sx @ C[:, :2]
        Sn = Sx + V + q + q.swapaxes(1, 2)
        Sx[:] = 0.5 * (Sn + Sn.swapaxes(1, 2))
        Sx[:, [0, 1], [0, 1]] += self.model.noise_var.numpy()
        z[:, :2] += M

    def _moments_posterior(self):
        """The current model's posterior as moment matching needs it, ``(X, β, prepared)``:
        the exact GP, or with ``inducing`` its FITC approximation on inducing inputs fitted
        once per model (:mod:`pmoloc.models.fitc`) and refreshed as points are appended."""
        from pmoloc.models.fitc import fit_inducing, fitc_posterior
        from pmoloc.models.moments import SEPosterior

        model, m = self.model, self.config.inducing
        cached = self._posterior
        if cached is None or cached[0] is not model or cached[1] != model.num_points:
            sparse = m is not None and model.num_points > m
            if sparse and (self._inducing is None or self._inducing[0] is not model):
                self._inducing = (model, fit_inducing(model, m))
            post = (
                fitc_posterior(model, self._inducing[1])
                if sparse
                else SEPosterior.from_model(model)
            )
            arrays = (post.inputs.numpy(), post.beta.numpy(), post.pre)
            self._posterior = cached = (model, model.num_points, arrays)
        return cached[2]


#: the builder moved to the factory, :mod:`pmoloc.config.builders`: served from here for one release
__getattr__ = forward(__name__, moved={"build_pmoloc_mpc": "pmoloc.config.builders.mpc"})
