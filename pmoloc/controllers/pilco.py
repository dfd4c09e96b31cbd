"""PILCO (Deisenroth & Rasmussen; pilco-matlab V0.9), the paper's Fig. 9a baseline (DESIGN §5).

Per iteration (one reference step):

1. ``learn``: re-fit the GP dynamics model on all data (:class:`GPDynamicsModel`, the same
   SE-ARD GP as PMOLOC, hyperparameters by marginal likelihood with PILCO's ``hypCurb``);
2. ``begin_iteration`` + first ``act``: re-optimise the policy for the segment's target
   ``r = reference[0]``: ``x_0 ~ N(x_now, diag(init_state_std²))`` is propagated ``H`` steps
   by moment matching through the policy and the GP (:func:`pilco_mm.propagate`), and the
   expected saturating cost ``J = Σ_{t=1..H} E[C(x_t)]`` (width ``cost_width`` on the
   normalised angle, pilco's ``lossSat``) is minimised over the policy parameters with L-BFGS
   (strong Wolfe) through autograd, warm-started from the previous policy;
3. ``act``: the squashed policy mean at the measured state, rounded to the valve's resolution.

The policy is an RBF network -- the mean of a GP on ``num_basis`` pseudo-inputs in the
normalised state box, unit signal variance and noise standard deviation 0.01 (pilco's
``congp``) -- with trainable centres, targets and lengthscales, squashed into
``[u_min, u_max]`` by ``gsat`` (``(9 sin z + sin 3z)/8``) or ``gsin``.

Design choices (see also :class:`PilcoConfig`):

* Timing. The optimisation runs in the first :meth:`PilcoController.act` of an iteration
  (``begin_iteration`` only records the target), from the state measured there: the closed
  loop times ``learn`` and ``act``, so the policy search is part of the run's compute time.
* Objective. ``objective="log"`` (default) minimises ``−log(H − J)``, a strictly increasing
  function of ``J``, hence with the same minimisers. With the paper's width 0.01 a target
  more than ~0.3 (normalised) away from the predicted states gives ``1 − E[C] ≈ e^{−450}``
  per step: ``J`` rounds to ``H`` in float64, its gradient (~1e-200) is below L-BFGS's
  curvature threshold, and the policy does not learn. ``log(H − J)`` is computed by
  ``logsumexp`` of the per-step log-terms and keeps its gradient at any distance.
  ``objective="linear"`` minimises ``J`` itself, as pilco-matlab does.
* Evaluation budget. L-BFGS stops after ``max_evals`` evaluations of ``J`` and its gradient
  (tolerances 0), which bounds the compute time of a run; the best point seen is kept, and a
  failed optimisation (non-finite values, a factorisation failure) keeps the previous policy.
* Policy initialisation: centres by a scrambled Sobol draw over the state box ``[0, 1]²``
  (drawn from the tight initial-state Gaussian they make a singular Gram matrix), targets
  ``0.1 · N(0, 1)`` (pilco's), lengthscales ``init_lengthscale`` (1.0: the state range, as
  pilco's scenarios use the state scale).
* One optimisation per iteration: a reference that varies inside a segment uses the policy
  optimised for its first sample (PILCO plans for a fixed target).
* Cost width: the paper's 0.01 (1.3° of sim A's range) makes a policy that switches between
  the pressure limits every period on the simulator (a limit cycle); ``cost_width=0.1``
  tracks far better with the same budget. Both are runs of Fig. 9a, whose report
  (``reports/fig9a.md``) gives their errors over seeds. The default stays the paper's.
* Dynamics-model noise: ``model.noise_floor`` is a variance (``GPConfig``); the default
  config sets 1e-4 (noise standard deviation ≥ 0.01 normalised), which satisfies DESIGN's
  "noise floor ≥ 1e-4" whether read as a variance or a standard deviation.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from pmoloc.controllers import check_bounds
from pmoloc.controllers.pilco_mm import (
    SQUASHES,
    RBFPolicy,
    SEPosterior,
    policy_moments,
    propagate,
    saturating_cost,
    squash_point,
)
from pmoloc.errors import ConfigError, ModelError
from pmoloc.models.gp import GPConfig, GPDynamicsModel
from pmoloc.types import NX, Decision

_DT = torch.float64
OBJECTIVES = ("log", "linear")


@dataclass(frozen=True)
class PilcoConfig:
    """Options of :class:`PilcoController` (DESIGN §5).

    Attributes:
        u_min, u_max: control bounds, kPa (the squashing range).
        x_min, x_max: angle bounds, degrees (the normalisation range of the angle).
        horizon: H, prediction steps of 0.1 s (30 = 3 s).
        num_basis: RBF centres of the policy.
        cost_width: width of the saturating cost on the normalised angle.
        max_evals: evaluations of the cost and its gradient per policy optimisation.
        squash: ``"gsat"`` or ``"gsin"``.
        init_state_std: standard deviation of the initial state distribution (normalised).
        init_lengthscale: initial RBF lengthscales (normalised state units).
        policy_input_noise: add half the learned noise variances to the policy's input
            covariance (pilco-matlab V0.9's "noisy state measurement" in ``propagate.m``).
        objective: ``"log"`` (``−log(H − J)``) or ``"linear"`` (``J``); same minimisers.
        resolution: the valve's resolution, kPa (commands are rounded to it; 0 = no rounding).
        threads: torch threads during model learning and policy search (0 = leave torch's
            setting). Both are many small operations: one thread avoids OpenMP spin-waiting,
            10-50x faster on a 2-core machine shared with other processes.
        seed: seed of the policy's initial centres and targets.
    """

    u_min: float
    u_max: float
    x_min: float
    x_max: float
    horizon: int = 30
    num_basis: int = 100
    cost_width: float = 0.01
    max_evals: int = 10
    squash: str = "gsat"
    init_state_std: float = 0.01
    init_lengthscale: float = 1.0
    policy_input_noise: bool = True
    objective: str = "log"
    resolution: float = 1.0
    threads: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        check_bounds(self.u_min, self.u_max, self.x_min, self.x_max)
        for key in ("horizon", "num_basis", "max_evals"):
            value = getattr(self, key)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ConfigError(f"controller.{key}", f"must be a positive integer, got {value}")
        for key in ("cost_width", "init_state_std", "init_lengthscale"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"controller.{key}", f"must be a finite number > 0, got {value}")
        if self.squash not in SQUASHES:
            raise ConfigError(
                "controller.squash", f"expected one of {sorted(SQUASHES)}, got {self.squash!r}"
            )
        if self.objective not in OBJECTIVES:
            raise ConfigError(
                "controller.objective", f"expected one of {OBJECTIVES}, got {self.objective!r}"
            )
        if isinstance(self.threads, bool) or int(self.threads) != self.threads or self.threads < 0:
            raise ConfigError("controller.threads", f"must be an integer >= 0, got {self.threads}")
        if not (math.isfinite(self.resolution) and self.resolution >= 0):
            raise ConfigError("controller.resolution", f"must be >= 0, got {self.resolution}")


@dataclass(frozen=True)
class PolicyOptimisation:
    """The outcome of one policy optimisation.

    Attributes:
        status: ``"optimised"``, ``"failed"`` (the previous policy is kept) or ``"flat"``
            (zero gradient at the start: nothing to do).
        target: the normalised target angle.
        evaluations: evaluations of the cost and its gradient.
        initial_cost, final_cost: expected cumulative cost ``J`` before and after.
        time_s: wall time.
        reason: why it failed, else empty.
    """

    status: str
    target: float
    evaluations: int
    initial_cost: float
    final_cost: float
    time_s: float
    reason: str = ""


@contextlib.contextmanager
def _torch_threads(n: int):
    """Run the block with ``n`` torch threads (``0``: unchanged), then restore the setting."""
    before = torch.get_num_threads()
    if n > 0 and n != before:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


class PilcoController:
    """PILCO: GP dynamics model + moment-matching policy search; implements ``Controller``.

    Args:
        config: controller options.
        model_config: GP options (the dynamics model).
        name: the name shown in logs.
    """

    def __init__(
        self, config: PilcoConfig, model_config: GPConfig | None = None, name: str = "pilco"
    ) -> None:
        self.config = c = config
        self.name = name
        self.model = GPDynamicsModel.for_actuator(c.u_min, c.u_max, c.x_min, c.x_max, model_config)
        self._x_low = np.array([c.x_min, c.u_min])
        self._x_scale = np.array([c.x_max - c.x_min, c.u_max - c.u_min])
        self.policy = RBFPolicy(c.num_basis, NX)
        self.theta = self.policy.initial(c.seed, c.init_lengthscale)
        with torch.no_grad():
            self._policy_post = self.policy.posterior(self.theta)
        self._dynamics: SEPosterior | None = None
        self._pending_target: float | None = None
        self.history: list[PolicyOptimisation] = []

    # ------------------------------------------------------------------ Controller protocol
    def learn(self, X: np.ndarray, U: np.ndarray, Y: np.ndarray) -> None:
        """Re-fit the dynamics GP on all data (``N x nx``, ``N x nu``, ``N x nx``)."""
        with _torch_threads(self.config.threads):
            self.model.fit(X, U, Y)
        self._dynamics = SEPosterior.from_model(self.model)

    def begin_iteration(self, reference: np.ndarray) -> None:
        """Schedule the policy optimisation for the target ``reference[0]``.

        The optimisation itself runs in the next :meth:`act` call, from the state measured
        there: the closed loop times ``learn`` and ``act`` (model and policy time), so the
        policy search is counted in the run's compute time.
        """
        if self._dynamics is None:
            raise ModelError("PILCO needs learn() before begin_iteration()")
        self._pending_target = float(np.asarray(reference, float).flat[0])

    def act(self, x: np.ndarray, r: float) -> Decision:
        """The squashed policy mean at ``x``, clipped and rounded. The first call after
        :meth:`begin_iteration` optimises the policy first; ``r`` is not used (the policy
        was optimised for the segment's first reference sample)."""
        c = self.config
        if self._pending_target is not None:
            target, self._pending_target = self._pending_target, None
            self.history.append(self.optimise(x, target))
        with torch.no_grad():
            z = RBFPolicy.mean(self._policy_post, self.normalise_state(x)[None, :])[0, 0]
            un = 0.5 + 0.5 * float(squash_point(z, c.squash))
        u = float(np.clip(c.u_min + un * (c.u_max - c.u_min), c.u_min, c.u_max))
        if c.resolution > 0:
            u = float(np.clip(np.round(u / c.resolution) * c.resolution, c.u_min, c.u_max))
        return Decision(u=u, u_opt=u, v=0.0)

    # ------------------------------------------------------------------ policy search
    def normalise_state(self, x: np.ndarray) -> torch.Tensor:
        """Physical state ``(nx,)`` -> normalised state (the GP's input units)."""
        return torch.as_tensor((np.asarray(x, float) - self._x_low) / self._x_scale, dtype=_DT)

    def initial_distribution(self, x: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """``N(x, diag(init_state_std²))`` in normalised units."""
        S0 = self.config.init_state_std**2 * torch.eye(NX, dtype=_DT)
        return self.normalise_state(x), S0

    def predict_trajectory(
        self, theta: torch.Tensor, m0: torch.Tensor, S0: torch.Tensor, target: float
    ) -> tuple[list[torch.Tensor], list[torch.Tensor], torch.Tensor]:
        """Propagate ``H`` steps; returns the means, covariances and per-step expected costs."""
        if self._dynamics is None:
            raise ModelError("the dynamics model has not been learned yet")
        c, dyn = self.config, self._dynamics
        pol = self.policy.posterior(theta)
        noise = dyn.noise_var / 2.0 if c.policy_input_noise else None
        m, S = m0, S0
        means, covs, costs = [], [], []
        for _ in range(c.horizon):
            m, S = propagate(m, S, pol, dyn, c.squash, noise)
            means.append(m)
            covs.append(S)
            costs.append(saturating_cost(m, S, target, c.cost_width))
        return means, covs, torch.stack(costs)

    def objective(
        self, theta: torch.Tensor, m0: torch.Tensor, S0: torch.Tensor, target: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loss, J)``: the minimised loss (``J`` or ``−log(H − J)``) and ``J``."""
        means, covs, costs = self.predict_trajectory(theta, m0, S0, target)
        J = costs.sum()
        if self.config.objective == "linear":
            return J, J
        w2 = self.config.cost_width**2
        log_q = torch.stack(
            [
                -0.5 * (m[0] - target) ** 2 / (w2 + S[0, 0]) - 0.5 * torch.log1p(S[0, 0] / w2)
                for m, S in zip(means, covs, strict=True)
            ]
        )
        return -torch.logsumexp(log_q, 0), J

    def optimise(self, x0: np.ndarray, r: float) -> PolicyOptimisation:
        """Minimise the expected cost over the policy parameters from ``N(x0, S0)``, target
        angle ``r`` (deg); keeps the previous policy on failure."""
        c = self.config
        tic = time.perf_counter()
        target = (r - c.x_min) / (c.x_max - c.x_min)
        m0, S0 = self.initial_distribution(x0)
        theta = self.theta.clone().requires_grad_(True)
        best = {"loss": math.inf, "J": math.inf, "theta": self.theta.clone()}
        first = {"J": math.nan}
        count = [0]

        def closure() -> torch.Tensor:
            count[0] += 1
            if theta.grad is not None:
                theta.grad = None
            try:
                loss, J = self.objective(theta, m0, S0, target)
                if not bool(torch.isfinite(loss)):
                    raise ModelError("non-finite expected cost")
                loss.backward()
                if not bool(torch.isfinite(theta.grad).all()):
                    raise ModelError("non-finite gradient")
            except (RuntimeError, ModelError):  # LinAlgError is a RuntimeError
                theta.grad = torch.zeros_like(theta)
                return torch.tensor(1e10, dtype=_DT)  # steer the line search away
            val = float(loss.detach())
            if math.isnan(first["J"]):
                first["J"] = float(J.detach())
            if val < best["loss"]:
                best.update(loss=val, J=float(J.detach()), theta=theta.detach().clone())
            return loss.detach()

        opt = torch.optim.LBFGS(
            [theta],
            lr=1.0,
            max_iter=c.max_evals,
            max_eval=c.max_evals,
            tolerance_grad=0.0,
            tolerance_change=0.0,
            history_size=50,
            line_search_fn="strong_wolfe",
        )
        status, reason = "optimised", ""
        try:
            with _torch_threads(c.threads):
                opt.step(closure)
        except (RuntimeError, ModelError) as exc:
            status, reason = "failed", f"{type(exc).__name__}: {exc}"
        if not math.isfinite(best["loss"]):
            status, reason = "failed", reason or "no finite evaluation"
        elif count[0] == 1 and theta.grad is not None and not bool(theta.grad.any()):
            status = "flat"
        if status != "failed":
            self.theta = best["theta"]
            with torch.no_grad():
                self._policy_post = self.policy.posterior(self.theta)
        return PolicyOptimisation(
            status=status,
            target=target,
            evaluations=count[0],
            initial_cost=first["J"],
            final_cost=best["J"],
            time_s=time.perf_counter() - tic,
            reason=reason,
        )

    def control_moments(
        self, m: torch.Tensor, S: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Moments of the normalised control at a Gaussian normalised state (for inspection)."""
        with torch.no_grad():
            return policy_moments(self._policy_post, m, S, self.config.squash)


def build_pilco(section: dict, actuator) -> PilcoController:
    """Build :class:`PilcoController` from a resolved ``controller`` config section.

    Args:
        section: the section (``name``, the :class:`PilcoConfig` keys and a ``model``
            sub-dict of :class:`~pmoloc.models.gp.GPConfig` keys); not modified.
        actuator: an object with ``u_min``, ``u_max``, ``x_min``, ``x_max``.

    Raises:
        ConfigError: naming ``controller.<key>`` for an unknown key or a bad value.
    """
    from pmoloc.build import from_section  # late import: pmoloc.build imports controllers

    c = dict(section)
    model = from_section(GPConfig, c.pop("model", None) or {}, "controller.model")
    name = c.pop("name", "pilco")
    if not isinstance(name, str):
        raise ConfigError("controller.name", f"expected a string, got {name!r}")
    cfg = from_section(
        PilcoConfig,
        c,
        "controller",
        u_min=float(actuator.u_min),
        u_max=float(actuator.u_max),
        x_min=float(actuator.x_min),
        x_max=float(actuator.x_max),
    )
    return PilcoController(cfg, model, name=name)
