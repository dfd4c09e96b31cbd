"""PILCO (Deisenroth & Rasmussen; pilco-matlab V0.9), the Fig. 9a baseline (docs/baselines.md).

Per iteration (one reference step): ``learn`` re-fits the GP dynamics model on all data;
the first ``act`` after ``begin_iteration`` re-optimises the RBF policy for the segment's
target by moment matching over ``H`` steps and L-BFGS on the expected saturating cost
(the evaluation and its gradient: :mod:`pmoloc.controllers.pilco.value`); every ``act``
applies the squashed policy mean at the measured state, rounded to the valve's resolution.
The settings are pilco-matlab's as the paper ran it (``conf/controller/pilco.yaml``; the
objective ``−log(H − J)`` and the search are explained in docs/baselines.md).

Design choices beyond docs/baselines.md (see also :class:`PilcoConfig`):

* Timing. The optimisation runs in the first :meth:`PilcoController.act` of an iteration
  (``begin_iteration`` only records the target), from the state measured there: the closed
  loop times ``learn`` and ``act``, so the policy search is part of the run's compute time.
* One optimisation per iteration: a reference that varies inside a segment uses the policy
  optimised for its first sample (PILCO plans for a fixed target).
* Cost width: the paper's 0.01 (1.3° of sim A's range) makes a policy that switches between
  the pressure limits every period on the simulator (a limit cycle); ``cost_width=0.1``
  tracks better. Both are runs of Fig. 9a, whose report (``reports/fig9a.md``) gives their
  errors over seeds. The default stays the paper's.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from pmoloc._moved import forward
from pmoloc.controllers.common import check_bounds, check_resolution, quantise
from pmoloc.controllers.pilco.value import PolicyValue, TrajectoryValue
from pmoloc.errors import ConfigError, ModelError, warn
from pmoloc.models.gp import GPConfig, GPDynamicsModel
from pmoloc.models.moments import (
    SQUASHES,
    RBFPolicy,
    SEPosterior,
    propagate,
    saturating_cost,
    squash_point,
)
from pmoloc.types import NX, Decision

_DT = torch.float64
OBJECTIVES = ("linear", "log")
LOG_LS_BOUND = math.log(1000.0)  #: |log ℓ| of the policy's lengthscales (PilcoController._bounds)
CENTRES = ("grid", "sobol")


@dataclass(frozen=True)
class PilcoConfig:
    """Options of :class:`PilcoController` (docs/baselines.md). The defaults are pilco-matlab's as
    the paper ran it (V0.9 code base at commit a0b48b7; the pilco-matlab name in brackets).

    Attributes:
        u_min, u_max: control bounds, kPa (the squashing range) [``policy.maxU``].
        x_min, x_max: angle bounds, degrees (the normalisation range of the angle).
        horizon: H, prediction steps of 0.1 s (30 = 3 s) [``H``].
        num_basis: RBF centres of the policy [``nc``, 100].
        cost_width: width of the saturating cost on the normalised angle [``cost.width``].
        line_searches: (L-)BFGS iterations of one policy optimisation, one line search each
            [``opt.length = 75`` of ``minimize.m``].
        evals_per_line_search: the most evaluations of one line search [``opt.MFEPLS = 30``].
        max_evals: a cap on the evaluations of one optimisation (``None``:
            ``line_searches * evals_per_line_search``, i.e. no cap beyond minimize.m's).
        squash: ``"gsat"`` ((9 sin z + sin 3z)/8) [``@gSat``] or ``"gsin"`` [``@gSin``].
        init_state_std: standard deviation of the initial state distribution (normalised)
            [``S0 = 0.01² I``].
        init_centres: ``"grid"`` (a ``k x k`` grid over ``[0.05, 0.95]²``, pilco-matlab's runs
            on this problem) or ``"sobol"`` (scrambled Sobol points over ``[0, 1]²``).
        init_lengthscale: initial RBF lengthscales, normalised state units
            [``policy.p.hyp = log(0.15)``].
        policy_input_noise: add half the learned noise variances to the policy's input
            covariance (V0.9's ``propagate.m``; HEAD, whose numbers the tests check,
            comments it out: ``false``).
        objective: ``"log"`` (``−log(H − J)``: the same minimisers as ``J``, and a gradient
            where ``J`` saturates) or ``"linear"`` (``J`` itself, pilco-matlab's ``value.m``;
            from a target more than ~0.3 away ``J`` rounds to ``H`` and its gradient to 0, so
            the search never starts -- the one default that is not pilco-matlab's, see the
            module's notes and Fig. 9a's report).
        resolution: the valve's resolution, kPa (commands are rounded to it; 0 = no rounding).
        threads: torch and BLAS threads of the policy search (model learning always runs on one:
            its factorisations' rounding depends on the thread count), fixed per run and
            logged with its config (``controller.threads``); never chosen from the machine's
            load. Default 1: on two shared cores two threads are slower (spinning OpenMP
            workers). The result does not depend on it: the one operation whose rounding
            did (the policy weights' triangular solves, split by thread in MKL) runs on one
            thread (:class:`~pmoloc.models.moments.RBFPolicy`), and the rest give the
            same bits on any number of threads (tested at the baseline's sizes).
        seed: seed of the policy's initial targets (and Sobol centres).
    """

    u_min: float
    u_max: float
    x_min: float
    x_max: float
    horizon: int = 30
    num_basis: int = 100
    cost_width: float = 0.01
    line_searches: int = 75
    evals_per_line_search: int = 30
    max_evals: int | None = None
    squash: str = "gsat"
    init_state_std: float = 0.01
    init_centres: str = "grid"
    init_lengthscale: float = 0.15
    policy_input_noise: bool = False
    objective: str = "log"
    resolution: float = 1.0
    threads: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        check_bounds(self.u_min, self.u_max, self.x_min, self.x_max)
        for key in ("horizon", "num_basis", "line_searches", "evals_per_line_search", "max_evals"):
            value = getattr(self, key)
            if key == "max_evals" and value is None:
                continue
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
        if self.init_centres not in CENTRES:
            raise ConfigError(
                "controller.init_centres",
                f"expected one of {CENTRES}, got {self.init_centres!r}",
            )
        if self.init_centres == "grid":
            k = round(self.num_basis ** (1.0 / NX))
            if k**NX != self.num_basis:
                raise ConfigError(
                    "controller.num_basis",
                    f"init_centres=grid needs a square number of centres (k x k), got "
                    f"{self.num_basis}; use {k * k} or init_centres=sobol",
                )
        if isinstance(self.threads, bool) or int(self.threads) != self.threads or self.threads < 1:
            raise ConfigError("controller.threads", f"must be an integer >= 1, got {self.threads}")
        check_resolution(self.resolution)

    @property
    def eval_budget(self) -> int:
        """The most evaluations of one policy optimisation."""
        full = self.line_searches * self.evals_per_line_search
        return full if self.max_evals is None else min(self.max_evals, full)


@dataclass(frozen=True)
class PolicyOptimisation:
    """The outcome of one policy optimisation.

    Attributes:
        status: ``"optimised"``; ``"stopped"`` (a non-finite cost or gradient, or a failed
            factorisation, ended the search: the best policy seen is kept); ``"failed"``
            (no finite evaluation: the previous policy is kept); or ``"flat"`` (zero gradient
            at the start: nothing to do).
        target: the normalised target angle.
        evaluations: evaluations of the cost and its gradient.
        initial_cost, final_cost: expected cumulative cost ``J`` before and after.
        time_s: wall time.
        reason: why it stopped or failed, else empty.
    """

    status: str
    target: float
    evaluations: int
    initial_cost: float
    final_cost: float
    time_s: float
    reason: str = ""


class _Stop(Exception):
    """Ends a policy optimisation (a non-finite value, a failed factorisation)."""


@contextlib.contextmanager
def _torch_threads(n: int):
    """Run the block with ``n`` torch threads, then restore the setting."""
    before = torch.get_num_threads()
    if n > 0 and n != before:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


@contextlib.contextmanager
def _search_threads(n: int):
    """Run the block with ``n`` torch threads and ``n`` threads of numpy's BLAS (the moments'
    ``N x N`` products run there), then restore both settings."""
    from threadpoolctl import threadpool_limits

    with _torch_threads(n), threadpool_limits(n, user_api="blas"):
        yield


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
        self.theta = self.policy.initial(c.seed, c.init_lengthscale, c.init_centres)
        with torch.no_grad():
            self._policy_post = self.policy.posterior(self.theta)
        self._dynamics: SEPosterior | None = None
        self._value: TrajectoryValue | None = None
        self._pending_target: float | None = None
        self.history: list[PolicyOptimisation] = []

    # ------------------------------------------------------------------ Controller protocol
    def learn(self, X: np.ndarray, U: np.ndarray, Y: np.ndarray) -> None:
        """Re-fit the dynamics GP on all data (``N x nx``, ``N x nu``, ``N x nx``)."""
        with _torch_threads(1):
            self.model.fit(X, U, Y)
        self._dynamics = SEPosterior.from_model(self.model)
        self._value = None  # the fused evaluation of the new model (built on first use)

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
        u = quantise(c.u_min + un * (c.u_max - c.u_min), c.resolution, c.u_min, c.u_max)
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
        """Propagate ``H`` steps with the torch moment matching
        (:func:`~pmoloc.models.moments.propagate`, autograd-differentiable); returns the
        means, covariances and per-step expected costs. For inspection and tests; the
        policy search uses :meth:`objective`."""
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

    def _engine(self) -> TrajectoryValue:
        if self._dynamics is None:
            raise ModelError("the dynamics model has not been learned yet")
        if self._value is None:
            c, dyn = self.config, self._dynamics
            noise = (dyn.noise_var / 2.0).numpy() if c.policy_input_noise else None
            self._value = TrajectoryValue(
                dyn, c.horizon, c.squash, c.cost_width, c.objective, noise
            )
        return self._value

    def objective(
        self, theta: torch.Tensor, m0: torch.Tensor, S0: torch.Tensor, target: float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loss, J)``: the minimised loss (``J`` or ``−log(H − J)``) and ``J``, by the
        fused evaluation (:mod:`pmoloc.controllers.pilco.value`); ``loss`` is
        differentiable in ``theta`` (one autograd node for the ``H`` steps)."""
        pol = self.policy.posterior(theta)
        return PolicyValue.apply(
            pol.inputs,
            pol.beta,
            pol.lengthscales,
            self._engine(),
            m0.detach().numpy(),
            S0.detach().numpy(),
            float(target),
        )

    def optimise(self, x0: np.ndarray, r: float) -> PolicyOptimisation:
        """Minimise the expected cost over the policy parameters from ``N(x0, S0)``, target
        angle ``r`` (deg), warm-started from the current policy.

        SciPy's L-BFGS-B (memory 100 pairs; the lengthscales boxed, :meth:`_bounds`) with
        pilco-matlab's budget:
        ``line_searches`` iterations of one line search of at most
        ``evals_per_line_search`` evaluations each, at most :attr:`PilcoConfig.eval_budget`
        evaluations in total, and no other stopping rule (``minimize.m`` has none but a
        failed line search). A non-finite cost or gradient, or a failed factorisation, stops
        the search (status ``"stopped"``, one ``warning:`` line naming the evaluation);
        the best policy evaluated is kept, the previous one if none was finite.
        """
        from scipy.optimize import minimize

        c = self.config
        tic = time.perf_counter()
        target = (r - c.x_min) / (c.x_max - c.x_min)
        m0, S0 = self.initial_distribution(x0)
        best = {"loss": math.inf, "J": math.inf, "theta": self.theta.clone()}
        first = {"J": math.nan, "flat": False}
        count = [0]

        def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
            count[0] += 1
            theta = torch.from_numpy(np.array(x, dtype=np.float64)).requires_grad_(True)
            try:
                with np.errstate(all="ignore"):  # a non-finite value is handled below
                    loss, J = self.objective(theta, m0, S0, target)
                    loss.backward()
            except (RuntimeError, ModelError) as exc:  # LinAlgError is a RuntimeError
                raise _Stop(f"evaluation {count[0]}: {type(exc).__name__}: {exc}") from exc
            val, grad = float(loss.detach()), theta.grad.numpy().copy()
            if not (math.isfinite(val) and np.isfinite(grad).all()):
                what = "expected cost" if not math.isfinite(val) else "gradient"
                raise _Stop(f"evaluation {count[0]}: non-finite {what} ({val})")
            if count[0] == 1:
                first.update(J=float(J.detach()), flat=not grad.any())
            if val < best["loss"]:
                best.update(loss=val, J=float(J.detach()), theta=theta.detach().clone())
            return val, grad

        status, reason = "optimised", ""
        try:
            with _search_threads(c.threads):
                minimize(
                    fun,
                    self.theta.numpy(),
                    jac=True,
                    method="L-BFGS-B",
                    bounds=self._bounds(),
                    options={
                        "maxiter": c.line_searches,
                        "maxls": c.evals_per_line_search,
                        "maxfun": c.eval_budget,
                        "maxcor": 100,
                        "gtol": 0.0,
                        "ftol": 0.0,
                    },
                )
        except _Stop as stop:
            status, reason = "stopped", str(stop)
        if not math.isfinite(best["loss"]):
            status, reason = "failed", reason or "no finite evaluation"
        elif first["flat"] and count[0] == 1:
            status = "flat"
        if status in ("stopped", "failed"):
            kept = "the previous policy" if status == "failed" else "the best policy seen"
            warn(f"PILCO policy search for target {r:.1f} deg {status} at {reason}; keeping {kept}")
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

    def _bounds(self) -> list[tuple[float | None, float | None]]:
        """L-BFGS-B's box: the lengthscales within a factor 1000 of the state range (``ℓ``
        from 0.001 to 1000: beyond, the network is a set of spikes or a constant, never a
        minimiser), centres and targets free. Without it, a long trial step of the line
        search (log ℓ ≈ 350 was seen) overflows ``ℓ²``, and near ``ℓ ≈ 1e-4`` the moments'
        rounding in a nearly singular state covariance gives a NaN cost -- where
        pilco-matlab's ``minimize.m`` bisects back, SciPy's line search cannot."""
        n = self.policy.num_basis * (self.policy.nx + self.policy.nu)
        return [(None, None)] * n + [(-LOG_LS_BOUND, LOG_LS_BOUND)] * self.policy.nx


#: the builder moved to the factory, :mod:`pmoloc.config.builders`: served from here for one release
__getattr__ = forward(__name__, moved={"build_pilco": "pmoloc.config.builders.pilco"})
