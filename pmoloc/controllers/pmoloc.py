"""PMOLOC: the paper's controller (Sections II–III, Algorithm 1; DESIGN.md §4).

Each decision:

1. predict the next angle ``N(μ_m, s²_m)`` for ``M`` candidate pressures ``u_m`` with the GP
   model (one vectorised call; only the angle output enters the cost);
2. ``u_opt = argmin_m E[C(x_{t+1})]`` among candidates whose predicted angle stays within
   ``[x_min, x_max]`` (the least-violating one when none does);
3. the virtual action (eqs. 10–11), in normalised units and kept across iterations:
   ``v ← v + λ (r − θ_t)``; ``u_t = clip(u_opt + v, u_min, u_max)`` rounded to the valve's
   resolution.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from pmoloc.controllers import check_bounds
from pmoloc.controllers.costs import COSTS, expected_cost_fn
from pmoloc.errors import ConfigError
from pmoloc.models.gp import GPConfig, GPDynamicsModel
from pmoloc.types import ANGLE, Decision

VARIANCES = ("total", "latent")  #: what the predictive variance in the cost includes


@dataclass(frozen=True)
class PmolocConfig:
    """Options of :class:`PmolocController` (DESIGN §4, Table I).

    Attributes:
        u_min, u_max: control bounds, kPa.
        x_min, x_max: angle bounds, degrees.
        sigma_c: cost width σc (normalised angle).
        error_gain: virtual-action learning gain λ.
        num_candidates: M.
        candidates: ``"grid"`` (M evenly spaced pressures) or ``"random"`` (M uniform draws).
        cost: ``"saturating"`` or ``"quadratic"``.
        variance: the predictive variance ``s²`` in the expected cost: ``"total"`` (the
            model's uncertainty plus the learned observation noise σn², DESIGN §4) or
            ``"latent"`` (the model's uncertainty only, the variance of the GP's latent
            function as in PILCO's ``gp0``, which the paper's eqs. 4-5 take over). The noise
            is the same for every candidate, so ``"latent"`` is the one that lets the cost
            tell well-modelled candidates from poorly modelled ones.
        resolution: the valve's resolution, kPa (commands are rounded to it; 0 = no rounding).
        virtual_limit: bound of |v| in normalised control units (anti-windup).
        online_updates: add every new transition to the GP posterior as it arrives (a
            rank-one update at the current hyperparameters, ~0.3 ms at N = 300), so decisions
            within an iteration already use it; hyperparameters are still re-learned once
            per iteration. Off by default: Algorithm 1 learns between iterations.
        seed: seed of the random candidates.
    """

    u_min: float
    u_max: float
    x_min: float
    x_max: float
    sigma_c: float = 0.1
    error_gain: float = 0.1
    num_candidates: int = 120
    candidates: str = "grid"
    cost: str = "saturating"
    variance: str = "total"
    resolution: float = 1.0
    virtual_limit: float = 1.0
    online_updates: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        check_bounds(self.u_min, self.u_max, self.x_min, self.x_max)
        if not self.sigma_c > 0:
            raise ConfigError("controller.sigma_c", f"must be > 0, got {self.sigma_c}")
        if not self.error_gain >= 0:
            raise ConfigError("controller.error_gain", f"must be >= 0, got {self.error_gain}")
        if int(self.num_candidates) != self.num_candidates or self.num_candidates < 1:
            raise ConfigError(
                "controller.num_candidates",
                f"must be a positive integer, got {self.num_candidates}",
            )
        from pmoloc.build import MAX_CANDIDATES  # the memory-derived bound, stated there

        if self.num_candidates > MAX_CANDIDATES:
            raise ConfigError(
                "controller.num_candidates",
                f"expected at most {MAX_CANDIDATES}, got {self.num_candidates:g}",
            )
        if self.candidates not in ("grid", "random"):
            raise ConfigError(
                "controller.candidates", f"expected 'grid' or 'random', got {self.candidates!r}"
            )
        if self.cost not in COSTS:
            raise ConfigError("controller.cost", f"expected one of {COSTS}, got {self.cost!r}")
        if self.variance not in VARIANCES:
            raise ConfigError(
                "controller.variance", f"expected one of {VARIANCES}, got {self.variance!r}"
            )
        if not self.resolution >= 0:
            raise ConfigError("controller.resolution", f"must be >= 0, got {self.resolution}")
        if not self.virtual_limit >= 0:
            raise ConfigError("controller.virtual_limit", f"must be >= 0, got {self.virtual_limit}")
        object.__setattr__(self, "num_candidates", int(self.num_candidates))


class PmolocController:
    """The PMOLOC controller: GP model + sampling-based optimal action + virtual action.

    Args:
        config: controller options.
        model_config: GP options.
        name: the name shown in logs.
    """

    def __init__(
        self, config: PmolocConfig, model_config: GPConfig | None = None, name: str = "pmoloc"
    ) -> None:
        self.config = c = config
        self.name = name
        self.model = GPDynamicsModel.for_actuator(c.u_min, c.u_max, c.x_min, c.x_max, model_config)
        self._cost = expected_cost_fn(c.cost)
        self._rng = np.random.default_rng(c.seed)
        self._grid = np.linspace(c.u_min, c.u_max, int(c.num_candidates))
        self._x_scale = c.x_max - c.x_min
        self._u_scale = c.u_max - c.u_min
        self.v = 0.0  # virtual action, normalised control units (v_0 = 0, kept across iterations)
        self._lock = threading.Lock()  # learn() may run in a background thread
        self._observed: list[tuple[np.ndarray, float, np.ndarray]] = []

    # ------------------------------------------------------------------ Controller protocol
    def learn(self, X: np.ndarray, U: np.ndarray, Y: np.ndarray) -> None:
        """Re-learn the GP on all data (``N x nx``, ``N x nu``, ``N x nx``).

        A new model is fitted (warm-started from the current one's hyperparameters), its
        decision cache prepared (the control expansion, and the grid's basis), and swapped in
        when ready, so ``act`` may run concurrently with the old model.
        """
        model = self.model.spawn()
        model.fit(X, U, Y)
        grid = self._grid[:, None] if self.config.candidates == "grid" else None
        model.prepare_candidates(grid, outputs=(ANGLE,))  # random: drawn anew, any set
        with self._lock:  # replay the transitions observed after the data's last row
            seen = self._observed
            last = next(
                (k for k in range(len(seen) - 1, -1, -1)
                 if seen[k][1] == U[-1, 0] and np.array_equal(seen[k][0], X[-1])
                 and np.array_equal(seen[k][2], Y[-1])),
                -1,
            )  # fmt: skip
            for x, u, y in seen[last + 1 :]:
                model.append(x, np.array([u]), y)
            seen.clear()
            self.model = model

    def observe(self, x: np.ndarray, u: float, y: np.ndarray) -> None:
        """A new transition ``x --u--> y``: added to the posterior if ``online_updates``
        (kept for the model being fitted in the background, if any, to take over)."""
        if not self.config.online_updates:
            return
        with self._lock:
            self._observed.append((np.array(x, float), float(u), np.array(y, float)))
            if self.model.hypers is not None:
                self.model.append(x, np.array([u]), y)

    def begin_iteration(self, reference: np.ndarray) -> None:
        """Nothing to prepare: PMOLOC decides one step ahead."""

    def candidates(self) -> np.ndarray:
        """The ``M`` candidate pressures of the next decision, kPa."""
        if self.config.candidates == "grid":
            return self._grid
        return self._rng.uniform(self.config.u_min, self.config.u_max, self.config.num_candidates)

    def optimal_action(self, x: np.ndarray, r: float) -> tuple[float, float]:
        """``u_opt`` of eq. 9 for state ``x`` (``(nx,)``) and target angle ``r``.

        Returns:
            ``(u_opt, expected cost of u_opt)``.
        """
        c = self.config
        U = self.candidates()
        mean, var = self.model.predict(x, U[:, None], outputs=(ANGLE,))
        mu, s2 = mean[:, 0], var[:, 0]
        if c.variance == "latent":  # remove the observation noise σn² (physical units)
            s2 = np.maximum(s2 - float(self.model.noise_var[ANGLE]) * self._x_scale**2, 0.0)
        cost = self._cost(
            (mu - c.x_min) / self._x_scale,
            s2 / self._x_scale**2,
            (r - c.x_min) / self._x_scale,
            c.sigma_c,
        )
        violation = np.maximum(c.x_min - mu, 0.0) + np.maximum(mu - c.x_max, 0.0)
        if violation.min() > 0.0:  # nothing feasible: least violation
            best = int(np.argmin(violation))
        else:
            best = int(np.argmin(np.where(violation > 0.0, np.inf, cost)))
        return float(U[best]), float(cost[best])

    def act(self, x: np.ndarray, r: float) -> Decision:
        """One decision: optimal action plus virtual action, clipped and rounded."""
        c = self.config
        u_opt, cost = self.optimal_action(x, r)
        v = self.v  # eq. 11: u_t = u_opt + v_t
        u = float(np.clip(u_opt + v * self._u_scale, c.u_min, c.u_max))
        if c.resolution > 0:
            u = float(np.clip(np.round(u / c.resolution) * c.resolution, c.u_min, c.u_max))
        # eq. 10: v_{t+1} = v_t + λ (r − x_t)
        self.v += c.error_gain * (r - float(x[ANGLE])) / self._x_scale
        self.v = float(np.clip(self.v, -c.virtual_limit, c.virtual_limit))
        return Decision(u=u, u_opt=u_opt, v=v * self._u_scale, expected_cost=cost)
