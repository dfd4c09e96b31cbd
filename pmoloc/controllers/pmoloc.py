"""PMOLOC: the paper's controller (Sections II–III, Algorithm 1; docs/method.md).

Each decision:

1. predict the next angle ``N(μ_m, s²_m)`` for ``M`` candidate pressures ``u_m`` with the GP
   model (one vectorised call; only the angle output enters the cost);
2. ``u_opt = argmin_m E[C(x_{t+1})]`` among candidates whose predicted angle stays within
   ``[x_min, x_max]`` (the least-violating one when none does), ranked by a monotone
   transform of ``E[C]`` that does not round to a tie far from the target
   (:func:`~pmoloc.controllers.costs.cost_rank_fn`);
3. the virtual action (eqs. 10–11), in normalised units and kept across iterations:
   ``v ← v + λ (r − θ_t)``; ``u_t = clip(u_opt + v, u_min, u_max)`` rounded to the valve's
   resolution.

With a history-aware model (``controller.model.history: k``, a NARX GP, see
:class:`~pmoloc.models.gp.GPConfig`) the controller keeps the last ``k`` states and applied
commands (:meth:`PmolocController.model_state`): each decision predicts from
``[x_t, x_{t-1}, u_{t-1}, …, x_{t-k}, u_{t-k}]`` and the candidate ``u_t``. The buffer is
updated in :meth:`~PmolocController.act` (the state and the applied command) and
:meth:`~PmolocController.observe` (a transition that did not come from ``act``; and the next
state, against which the next decision's state is checked); it continues across iterations,
which run back to back on one plant trajectory. A state that does not continue the last
observed transition starts a new trajectory (the buffer is emptied), as in the training data
(:func:`~pmoloc.models.gp.lag_features`); the first ``learn`` seeds the buffer from the end of
its data. Lags reaching before the start of the trajectory repeat its first state and
command; at its very first step they are the current state and the candidate command (no
factorisation then: one direct prediction).
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

from pmoloc import seeding
from pmoloc.controllers.common import check_bounds, check_resolution, quantise
from pmoloc.controllers.costs import COSTS, cost_rank_fn, expected_cost_fn
from pmoloc.errors import ConfigError
from pmoloc.models.gp import GPConfig, GPDynamicsModel, lag_features
from pmoloc.types import ANGLE, Decision

VARIANCES = ("total", "latent")  #: what the predictive variance in the cost includes
#: the least cost width σc (normalised angle: 1e-6 of the range, ~1e-4° on a 100° range, is
#: below any sensor's resolution); 1/σc² = 1e12 stays far from overflow, 1e-300 gives inf and a
#: division by zero
MIN_SIGMA_C = 1e-6
#: The most candidate actions M of a decision (``controller.num_candidates``). Measured
#: (actuator A, ``learn`` on 150 transitions, then one ``act``): the GP's decision cache takes
#: about 650 bytes per candidate -- a grid's basis at every fit, random candidates' at every
#: decision -- so 100 000 candidates take ~65 MB (1e7 took 7 GB, then failed to allocate), and
#: a decision ~0.03 s (grid) to ~0.09 s (random) on one core: about the 0.1 s control period,
#: beyond which no decision is made in time. The paper's largest M is 1200 (Fig. 9b).
MAX_CANDIDATES = 100_000


@dataclass(frozen=True)
class PmolocConfig:
    """Options of :class:`PmolocController` (docs/method.md, Table I).

    Attributes:
        u_min, u_max: control bounds, kPa.
        x_min, x_max: angle bounds, degrees.
        sigma_c: cost width σc (normalised angle).
        error_gain: virtual-action learning gain λ.
        num_candidates: M.
        candidates: ``"grid"`` (M evenly spaced pressures) or ``"random"`` (M uniform draws).
        cost: ``"saturating"`` or ``"quadratic"``.
        variance: the predictive variance ``s²`` in the expected cost: ``"total"`` (the
            model's uncertainty plus the learned observation noise σn², docs/method.md) or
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
        if not self.sigma_c >= MIN_SIGMA_C:  # the cost's weight 1/σc² must be a finite number
            raise ConfigError(
                "controller.sigma_c",
                f"must be at least {MIN_SIGMA_C:g} (a "
                f"normalised cost width; 1/sigma_c^2 overflows), got {self.sigma_c}",
            )
        if not self.error_gain >= 0:
            raise ConfigError("controller.error_gain", f"must be >= 0, got {self.error_gain}")
        if int(self.num_candidates) != self.num_candidates or self.num_candidates < 1:
            raise ConfigError(
                "controller.num_candidates",
                f"must be a positive integer, got {self.num_candidates}",
            )
        if self.num_candidates > MAX_CANDIDATES:
            raise ConfigError(
                "controller.num_candidates",
                f"expected at most {MAX_CANDIDATES} candidates (~650 bytes and ~1 us of a "
                f"decision each, see pmoloc.controllers.pmoloc.MAX_CANDIDATES), "
                f"got {self.num_candidates:g}",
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
        check_resolution(self.resolution)
        if not self.virtual_limit >= 0:
            raise ConfigError("controller.virtual_limit", f"must be >= 0, got {self.virtual_limit}")
        object.__setattr__(self, "num_candidates", int(self.num_candidates))


def best_index(cost: np.ndarray, violation: np.ndarray) -> int:
    """The cheapest candidate whose predicted angle stays within the bounds; when none does,
    the least violating one."""
    if violation.min() > 0.0:
        return int(np.argmin(violation))
    return int(np.argmin(np.where(violation > 0.0, np.inf, cost)))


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
        self._rank = cost_rank_fn(c.cost)
        self._rng = seeding.rng(c.seed, "candidates")
        self._grid = np.linspace(c.u_min, c.u_max, int(c.num_candidates))
        self._x_scale = c.x_max - c.x_min
        self._u_scale = c.u_max - c.u_min
        self.v = 0.0  # virtual action, normalised control units (v_0 = 0, kept across iterations)
        self._lock = threading.Lock()  # learn() may run in a background thread
        self._observed: list[tuple[np.ndarray, float, np.ndarray]] = []
        # history (NARX model): the last k (state, applied command), most recent first
        self._history = self.model.history
        self._lags: deque[tuple[np.ndarray, float]] = deque(maxlen=max(self._history, 1))
        self._lag_next: np.ndarray | None = None  # the state the next decision should be in
        self._lag_pending: tuple[np.ndarray, float, np.ndarray] | None = None  # from act

    # ------------------------------------------------------------------ Controller protocol
    def learn(self, X: np.ndarray, U: np.ndarray, Y: np.ndarray) -> None:
        """Re-learn the GP on all data (``N x nx``, ``N x nu``, ``N x nx``).

        A new model is fitted (warm-started from the current one's hyperparameters), its
        decision cache prepared (the control expansion, and the grid's basis), and swapped in
        when ready, so ``act`` may run concurrently with the old model.
        """
        first = self.model.hypers is None  # no decision has used the buffer yet
        model = self.model.spawn()
        model.fit(X, U, Y)
        grid = self._grid[:, None] if self.config.candidates == "grid" else None
        model.prepare_candidates(grid, outputs=(ANGLE,))  # random: drawn anew, any set
        with self._lock:  # replay the transitions observed after the data's last row
            if self._history and first:
                self._seed_lags(X, U, Y)
            seen = self._observed  # (model state, u, next state); its first nx: the state
            nx = X.shape[1]
            last = next(
                (
                    k
                    for k in range(len(seen) - 1, -1, -1)
                    if seen[k][1] == U[-1, 0]
                    and np.array_equal(seen[k][0][:nx], X[-1])
                    and np.array_equal(seen[k][2], Y[-1])
                ),
                -1,
            )
            replay = seen[last + 1 :]
            if self._history and replay:  # their lags as the next fit will build them
                k = self._history
                rx = np.array([p[0][:nx] for p in replay])
                ru = np.array([[p[1]] for p in replay])
                ry = np.array([p[2] for p in replay])
                XX, UU, YY = (
                    np.vstack([X[-k:], rx]),
                    np.vstack([U[-k:], ru]),
                    np.vstack([Y[-k:], ry]),
                )
                S = lag_features(XX, UU, YY, k)[-len(replay) :]
                replay = list(zip(S, ru[:, 0], ry, strict=True))
            for x, u, y in replay:
                model.append(x, np.array([u]), y)
            seen.clear()
            self.model = model

    def observe(self, x: np.ndarray, u: float, y: np.ndarray) -> None:
        """A new transition ``x --u--> y``: added to the posterior if ``online_updates``
        (kept for the model being fitted in the background, if any, to take over). With
        history it also advances the lag buffer (see the module docstring)."""
        s = x
        if self._history:
            with self._lock:
                s = self._observe_lags(np.array(x, float), float(u), np.array(y, float))
        if not self.config.online_updates:
            return
        with self._lock:
            self._observed.append((np.array(s, float), float(u), np.array(y, float)))
            if self.model.hypers is not None:
                self.model.append(s, np.array([u]), y)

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
        U = self.candidates()
        if self._history:
            mean, var = self._predict_with_lags(x, U)
        else:
            mean, var = self.model.predict(x, U[:, None], outputs=(ANGLE,))
        args = self._cost_args(mean[:, 0], var[:, 0], r)
        cost, violation = self._cost(*args), self.bound_violation(mean[:, 0])
        best = best_index(self._rank(*args), violation)
        return float(U[best]), float(cost[best])

    def predicted_costs(
        self, mu: np.ndarray, s2: np.ndarray, r: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Expected cost (eq. 9's ``E[C]``) and bound violation (deg) of predicted angles
        ``N(mu, s2)`` (deg, deg², any shape) for the target ``r``."""
        return self._cost(*self._cost_args(mu, s2, r)), self.bound_violation(mu)

    def _cost_args(self, mu: np.ndarray, s2: np.ndarray, r: float) -> tuple:
        """The cost's arguments: mean, variance (without σn² for ``latent``) and target in
        normalised units, and σc."""
        c = self.config
        if c.variance == "latent":  # remove the observation noise σn² (physical units)
            s2 = np.maximum(s2 - float(self.model.noise_var[ANGLE]) * self._x_scale**2, 0.0)
        return (
            (mu - c.x_min) / self._x_scale,
            s2 / self._x_scale**2,
            (r - c.x_min) / self._x_scale,
            c.sigma_c,
        )

    def bound_violation(self, mu: np.ndarray) -> np.ndarray:
        """How far predicted angles ``mu`` lie outside ``[x_min, x_max]``, deg (0 inside)."""
        c = self.config
        return np.maximum(c.x_min - mu, 0.0) + np.maximum(mu - c.x_max, 0.0)

    def act(self, x: np.ndarray, r: float) -> Decision:
        """One decision: optimal action plus virtual action, clipped and rounded."""
        c = self.config
        if self._history:
            self._check_continuity(x)
        u_opt, cost = self.optimal_action(x, r)
        v = self.v  # eq. 11: u_t = u_opt + v_t
        u = quantise(u_opt + v * self._u_scale, c.resolution, c.u_min, c.u_max)
        if self._history:
            self._push_lag(np.array(x, float), u)
        # eq. 10: v_{t+1} = v_t + λ (r − x_t)
        self.v += c.error_gain * (r - float(x[ANGLE])) / self._x_scale
        self.v = float(np.clip(self.v, -c.virtual_limit, c.virtual_limit))
        return Decision(u=u, u_opt=u_opt, v=v * self._u_scale, expected_cost=cost)

    # ------------------------------------------------------------------ history (NARX)
    def model_state(self, x: np.ndarray, u: float | np.ndarray | None = None) -> np.ndarray:
        """The model's state input at state ``x`` with the lag buffer as it is:
        ``[x_t, x_{t-1}, u_{t-1}, …, x_{t-k}, u_{t-k}]`` (``(ns,)``; ``x`` itself without
        history). Lags before the start of the trajectory repeat its first state and command;
        with an empty buffer (the trajectory's first step) they are ``x`` and the command
        ``u`` (required then; an array of ``M`` commands gives ``M x ns``)."""
        x = np.asarray(x, float)
        k = self._history
        if not k:
            return x
        lags = list(self._lags)
        if lags:
            lags += [lags[-1]] * (k - len(lags))
            return np.concatenate([x] + [np.append(xl, ul) for xl, ul in lags[:k]])
        if u is None:
            raise ValueError("the lag buffer is empty: the command u is needed")
        u = np.asarray(u, float)
        if u.ndim == 0:
            return np.concatenate([x] + [np.append(x, u)] * k)
        S = np.empty((len(u), self.model.ns))
        S[:, : x.size] = x
        for j in range(k):
            o = x.size + j * (x.size + 1)
            S[:, o : o + x.size] = x
            S[:, o + x.size] = u
        return S

    @property
    def decision_state(self) -> np.ndarray | None:
        """With history: the last decision's model state, until :meth:`observe` takes it in."""
        return None if self._lag_pending is None else self._lag_pending[2]

    def _predict_with_lags(self, x: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The angle's predictive distribution for candidates ``U`` from the NARX state:
        through the decision cache (one solve) when the buffer has lags, else (the first step
        of a trajectory: the lag commands are the candidates) one direct prediction."""
        if self._lags:
            return self.model.predict(self.model_state(x), U[:, None], outputs=(ANGLE,))
        return self.model.predict(self.model_state(x, U), U[:, None], outputs=(ANGLE,))

    def _check_continuity(self, x: np.ndarray) -> None:
        """A state other than the last observed next state starts a new trajectory."""
        nxt = self._lag_next
        if nxt is not None and not np.array_equal(np.asarray(x, float), nxt):
            self._lags.clear()
        self._lag_next = None

    def _push_lag(self, x: np.ndarray, u: float) -> None:
        """After a decision: remember ``(x, u)`` (and the model state of the transition, for
        ``observe``)."""
        s = self.model_state(x, u)
        self._lags.appendleft((x, float(u)))
        self._lag_pending = (x, float(u), s)

    def _observe_lags(self, x: np.ndarray, u: float, y: np.ndarray) -> np.ndarray:
        """Advance the buffer with transition ``x --u--> y`` (unless ``act`` already did) and
        return the transition's model state."""
        p = self._lag_pending
        self._lag_pending = None
        if p is not None and p[1] == u and np.array_equal(p[0], x):
            s = p[2]
        else:  # a step that did not come from act (e.g. a command held while learning)
            self._check_continuity(x)
            s = self.model_state(x, u)
            self._lags.appendleft((x, u))
        self._lag_next = y
        return s

    def _seed_lags(self, X: np.ndarray, U: np.ndarray, Y: np.ndarray) -> None:
        """At the first ``learn``: fill the buffer from the end of the data (the last rows of
        its trajectory, most recent first), as if the next decision continued its last
        transition. Transitions observed while it was learning (commands held, in the
        background) stay in front if they continue the data."""
        lags = self._lags
        if lags and not np.array_equal(lags[-1][0], Y[-1]):
            return  # they started a trajectory of their own
        if not lags:
            self._lag_next = np.array(Y[-1], float)
        for t in range(len(X) - 1, -1, -1):
            if len(lags) == self._history:
                break
            lags.append((np.array(X[t], float), float(U[t, 0])))
            if t == 0 or not np.array_equal(X[t], Y[t - 1]):
                break
