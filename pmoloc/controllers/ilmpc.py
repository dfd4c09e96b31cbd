"""ILMPC: the authors' earlier iterative-learning MPC (Fig. 9c's baseline; docs/baselines.md).

**This is a documented reconstruction.** The ILMPC paper (the PMOLOC paper's ref. [26]) is not
available; what is known is the structure in docs/baselines.md and the two gains the PMOLOC paper
quotes (learning step size 0.1, feed-forward gain 10). Everything else below is a choice made
here and labelled as such; results carry :attr:`IlmpcController.label`,
``"ILMPC (reconstruction)"``.

Per iteration ``j`` (one reference segment) and step ``k`` (angle ``θ`` in deg, ``u`` in kPa):

1. Prediction model ``θ(k+1) = a θ(k) + b u(k) + d``, fitted by least squares on the angle of
   the data given to ``learn`` (choice: on all data at every iteration, ``fit_data: all``;
   ``initial`` keeps the fit of the first call, the initial random data, as
   docs/baselines.md words it).
2. Offset correction at every step from the last one-step prediction error (choice: a
   first-order filter ``d ← d + α (θ_meas − θ_pred)``, ``α = offset_gain``, default 1, i.e. the
   last residual); a refit resets ``d`` to the fitted value.
3. P-type iterative learning of the feed-forward, ``φ_{j+1}(k) = φ_j(k) + γ e_j(k+δ)``,
   ``u_ff(k) = K_ff φ_j(k)``, where ``e_j(k+δ)`` is the error of the angle measured ``δ``
   samples after ``u(k)`` was applied, against the reference it is scored with (eq. 12:
   ``r(k+δ−1) − θ(k+δ)``). Indexing across iterations with different targets (choice,
   ``memory``):

   * ``step`` (default): ``φ`` is stored per time index within the segment *per degree of
     step*, ``φ_j(k) = s_j φ̃(k)`` with the step size ``s_j = r_j(0) − θ_j(0)``, and learned
     from the normalised error: ``φ̃(k) ← φ̃(k) + γ e_j(k+δ) / s_j`` (skipped for
     ``|s_j| < min_step`` deg, where there is no transient to learn from). In this framework
     every iteration is a new step command, so the shape of the transient is what repeats;
     up and down steps share it with a sign. When the same step repeats (same ``s``) this is
     exactly the P-type law above.
   * ``time``: the literal law, ``φ(k)`` in degrees keyed by the time index within the
     segment and shared by all segments; faithful only when the same reference repeats.

   ``|u_ff|`` is bounded by the input range (anti-windup: ``|φ̃| ≤ (u_max − u_min) /
   (K_ff (x_max − x_min))``, ``|φ| ≤ (u_max − u_min) / K_ff``).
4. MPC feedback ``u_fb`` over ``Np`` (``horizon``) predicted angles and ``Nc``
   (``control_horizon``) moves (held after ``Nc``), with the known future ``u_ff`` inside the
   prediction; cost, in normalised units (angle / angle range, kPa / input range),
   ``w_e Σ_{i=1..Np} (r(k+i−1) − θ̂(k+i))² + w_Δ Σ_{i<Nc} (u_fb(k+i) − u_fb(k+i−1))²``
   (choice: the Δu penalty acts on the feedback part, so the learned feed-forward moves are
   free), subject to ``u_min ≤ u_fb + u_ff ≤ u_max`` and ``|Δu| ≤ du_max`` on the total
   command for the ``Nc`` moves. The QP is solved exactly by a primal active-set method
   (:func:`solve_qp`). Future references come from the segment (held after its end), so do
   future ``u_ff``. Defaults (choices): ``w_e = w_Δ = 1`` (equal weights in normalised
   units: a damped MPC that leaves the transient to the learning; ``w_Δ = 0.1`` is near
   dead-beat already), ``du_max`` = the input range (no tighter than PMOLOC's bounds).
5. ``u = u_fb + u_ff`` of the first move, rounded to 1 kPa within bounds and rate bound;
   ``Decision(u, u_opt=u_fb, v=u_ff)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from pmoloc.controllers.common import check_bounds
from pmoloc.errors import ConfigError, ModelError, PmolocError
from pmoloc.types import ANGLE, Decision

LABEL = "ILMPC (reconstruction)"


@dataclass(frozen=True)
class IlmpcConfig:
    """Options of :class:`IlmpcController` (docs/baselines.md; the non-paper values are choices).

    Attributes:
        u_min, u_max: control bounds, kPa.
        x_min, x_max: angle bounds, deg (they set the normalisation of the cost).
        learning_gain: γ, the ILC learning step size (paper: 0.1).
        feedforward_gain: K_ff, kPa per degree of ``φ`` (paper: 10).
        delay: δ, samples between ``u(k)`` and the error that updates ``φ(k)``.
        horizon: Np, predicted steps.
        control_horizon: Nc, free moves (``1 ≤ Nc ≤ Np``).
        tracking_weight: w_e, weight of the normalised angle error.
        du_weight: w_Δ, weight of the normalised feedback move.
        du_max: bound of ``|u(k) − u(k−1)|``, kPa per step; ``None``: the input range
            ``u_max − u_min`` (a bound that never binds alone, like PMOLOC's; the default).
        offset_gain: α, filter gain of the offset correction, in ``(0, 1]``.
        fit_data: ``"all"`` (refit at every ``learn``) or ``"initial"`` (first call only).
        memory: ``"step"`` (φ per degree of step) or ``"time"`` (φ in degrees).
        min_step: smallest step (deg) learned from with ``memory="step"``.
        resolution: the valve's resolution, kPa (0 = no rounding).
        seed: unused (the controller is deterministic); kept for a uniform config.
    """

    u_min: float
    u_max: float
    x_min: float
    x_max: float
    learning_gain: float = 0.1
    feedforward_gain: float = 10.0
    delay: int = 1
    horizon: int = 10
    control_horizon: int = 3
    tracking_weight: float = 1.0
    du_weight: float = 1.0
    du_max: float | None = None
    offset_gain: float = 1.0
    fit_data: str = "all"
    memory: str = "step"
    min_step: float = 5.0
    resolution: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        def bad(key: str, expected: str) -> ConfigError:
            return ConfigError(
                f"controller.{key}", f"expected {expected}, got {getattr(self, key)!r}"
            )

        check_bounds(self.u_min, self.u_max, self.x_min, self.x_max)
        for key in ("learning_gain", "feedforward_gain", "du_weight", "min_step", "resolution"):
            if not (np.isfinite(getattr(self, key)) and getattr(self, key) >= 0):
                raise bad(key, "a finite number >= 0")
        if self.du_max is None:
            object.__setattr__(self, "du_max", float(self.u_max - self.u_min))
        for key in ("tracking_weight", "du_max"):
            if not (np.isfinite(getattr(self, key)) and getattr(self, key) > 0):
                raise bad(key, "a finite number > 0")
        if not 0 < self.offset_gain <= 1:
            raise bad("offset_gain", "a value in (0, 1]")
        for key, low in (("delay", 1), ("horizon", 1), ("control_horizon", 1)):
            value = getattr(self, key)
            if isinstance(value, bool) or int(value) != value or value < low:
                raise bad(key, f"an integer >= {low}")
        if self.control_horizon > self.horizon:
            raise bad("control_horizon", f"an integer <= horizon ({self.horizon})")
        if self.fit_data not in ("all", "initial"):
            raise bad("fit_data", "'all' or 'initial'")
        if self.memory not in ("step", "time"):
            raise bad("memory", "'step' or 'time'")


@dataclass(frozen=True)
class ArxModel:
    """``θ(k+1) = a θ(k) + b u(k) + d`` (deg, kPa)."""

    a: float
    b: float
    d: float


def fit_arx(theta: np.ndarray, u: np.ndarray, theta_next: np.ndarray) -> ArxModel:
    """Least-squares fit of :class:`ArxModel` to ``N`` transitions (``N``-vectors).

    Raises:
        ModelError: with fewer than 3 points, a rank-deficient regressor (e.g. constant
            input) or a gain ``b <= 0`` (no control authority in the model).
    """
    theta, u, theta_next = (np.asarray(v, dtype=float).ravel() for v in (theta, u, theta_next))
    if theta.size < 3 or not theta.size == u.size == theta_next.size:
        raise ModelError(f"ARX fit needs >= 3 transitions of equal length, got {theta.size}")
    Phi = np.column_stack([theta, u, np.ones_like(u)])
    coef, _, rank, _ = np.linalg.lstsq(Phi, theta_next, rcond=None)
    if rank < 3:
        raise ModelError("ARX fit: the data do not excite θ, u and the offset (rank < 3)")
    a, b, d = (float(c) for c in coef)
    if not b > 0:
        raise ModelError(f"ARX fit: expected an input gain b > 0 deg/kPa, found b = {b:.4g}")
    return ArxModel(a, b, d)


def solve_qp(
    H: np.ndarray, f: np.ndarray, A: np.ndarray, b: np.ndarray, z0: np.ndarray, tol: float = 1e-10
) -> np.ndarray:
    """Exact minimiser of ``½ zᵀHz + fᵀz`` s.t. ``A z ≤ b`` (primal active set).

    Nocedal & Wright, Algorithm 16.3: from the feasible ``z0`` with an empty working set, take
    equality-constrained Newton steps, block at the first constraint hit, and drop the
    constraint with the most negative multiplier; ties go to the lowest index, so the result
    is deterministic. ``H`` (``n x n``) must be positive definite.

    Args:
        H, f: ``n x n`` and ``n`` cost terms.
        A, b: ``m x n`` and ``m`` constraints.
        z0: a feasible ``n``-vector.
        tol: absolute tolerance (use well-scaled, normalised units).

    Returns:
        The ``n``-vector minimiser.

    Raises:
        PmolocError: if ``z0`` is infeasible or the method does not terminate.
    """
    z = np.asarray(z0, dtype=float).copy()
    n = z.size
    if np.any(A @ z > b + 1e-8):
        raise PmolocError("solve_qp: the starting point violates the constraints")
    work: list[int] = []
    for _ in range(50 * (n + len(b)) + 50):
        g = H @ z + f
        Aw = A[work]
        kkt = np.block([[H, Aw.T], [Aw, np.zeros((len(work), len(work)))]])
        sol = np.linalg.solve(kkt, np.concatenate([-g, np.zeros(len(work))]))
        p, lam = sol[:n], sol[n:]
        if np.linalg.norm(p) <= tol * (1.0 + np.linalg.norm(z)):
            if not work or lam.min() >= -tol:
                return z
            del work[int(np.argmin(lam))]
            continue
        Ap = A @ p
        alpha, block = 1.0, -1
        for i in range(len(b)):
            if i not in work and Ap[i] > tol:
                step = max(b[i] - A[i] @ z, 0.0) / Ap[i]
                if step < alpha:
                    alpha, block = step, i
        z = z + alpha * p
        if block >= 0:
            work.append(block)
    raise PmolocError("solve_qp: the active-set method did not terminate")


class IlmpcController:
    """ILMPC (reconstruction): ARX model + offset correction + P-type ILC + constrained MPC.

    Args:
        config: controller options.
        name: the name shown in logs (the config's ``name``).

    Attributes:
        label: ``"ILMPC (reconstruction)"``, for figures and tables.
        model: the current :class:`ArxModel` (``None`` before ``learn``), ``d`` corrected.
        phi: the learned feed-forward memory (``φ̃`` per degree of step, or ``φ`` in deg).
    """

    label = LABEL

    def __init__(self, config: IlmpcConfig, name: str = "ilmpc") -> None:
        self.config = c = config
        self.name = name
        self.model: ArxModel | None = None
        self.phi = np.zeros(0)
        self._xs, self._us = c.x_max - c.x_min, c.u_max - c.u_min
        nc = c.control_horizon
        self._D = np.eye(nc) - np.eye(nc, k=-1)  # feedback moves u_fb(i) − u_fb(i−1)
        rows = np.eye(nc)
        # constraints on z = u_fb / us: box (u_max, u_min) and rate (up, down) of the total
        self._A = np.vstack([rows, -rows, self._D, -self._D])
        self._ref = np.zeros(0)
        self._new_iteration = False
        self._seg: dict[str, Any] = {}  # current segment: ff profile, step, measured angles
        self._prev: tuple[float, float] | None = None  # (θ, u) of the last action
        self._u_prev: float | None = None
        self._fb_prev = 0.0

    # ------------------------------------------------------------------ Controller protocol
    def learn(self, X: np.ndarray, U: np.ndarray, Y: np.ndarray) -> None:
        """Fit the ARX model on the angle of ``N x nx`` states, ``N x nu`` controls and next
        states (all of them, or only at the first call with ``fit_data="initial"``)."""
        U = np.asarray(U, dtype=float).reshape(len(U), -1)
        if self.model is None or self.config.fit_data == "all":
            self.model = fit_arx(X[:, ANGLE], U[:, 0], Y[:, ANGLE])
        if self._u_prev is None and len(U):  # the last command applied (feedback part: all)
            self._u_prev = float(np.clip(U[-1, 0], self.config.u_min, self.config.u_max))
            self._fb_prev = self._u_prev

    def begin_iteration(self, reference: np.ndarray) -> None:
        """Store the segment's reference angles (``T``); the feed-forward is set up at its
        first step, when the step size is known."""
        self._ref = np.asarray(reference, dtype=float).ravel()
        self._new_iteration = True

    def act(self, x: np.ndarray, r: float) -> Decision:
        """One decision for state ``x`` (``(nx,)``) and reference angle ``r`` (deg)."""
        if self.model is None:
            raise ModelError("ILMPC: call learn() before act()")
        c, theta = self.config, float(x[ANGLE])
        if self._prev is not None:  # offset correction from the last prediction error
            m = self.model
            pred = m.a * self._prev[0] + m.b * self._prev[1] + m.d
            self.model = ArxModel(m.a, m.b, m.d + c.offset_gain * (theta - pred))
        if self._new_iteration or not self._seg:
            self._start_segment(theta, r)
        seg = self._seg
        k = len(seg["angles"])
        seg["angles"].append(theta)
        if self._u_prev is None:
            self._u_prev = c.u_min
        idx = np.minimum(k + np.arange(c.horizon), len(seg["ref"]) - 1)
        r_h, ff_h = seg["ref"][idx], seg["ff"][idx]
        r_h[0] = r
        u_fb = self._mpc(theta, r_h, ff_h)
        u = self._round(u_fb + ff_h[0])
        self._prev, self._u_prev, self._fb_prev = (theta, u), u, u - ff_h[0]
        return Decision(u=u, u_opt=u_fb, v=float(ff_h[0]))

    @property
    def feedforward(self) -> np.ndarray:
        """``u_ff`` of the current segment, kPa, one per step (``T``; empty before ``act``)."""
        return self._seg["ff"].copy() if self._seg else np.zeros(0)

    # ------------------------------------------------------------------ iterative learning
    def _start_segment(self, theta: float, r: float) -> None:
        """Close the previous segment (ILC update), then set up this one's feed-forward."""
        if self._seg:
            # the state at the first step of a segment is the last measured angle of the last
            self._seg["angles"].append(theta)
            self._learn_feedforward(self._seg)
        ref = self._ref if self._ref.size else np.array([r], dtype=float)
        step = float(ref[0] - theta)
        T, phi = len(ref), self.phi
        mem = np.concatenate([phi[:T], np.zeros(max(T - phi.size, 0))])
        scale = step if self.config.memory == "step" else 1.0
        ff = np.clip(self.config.feedforward_gain * scale * mem, -self._us, self._us)
        self._seg = {"ref": ref.copy(), "ff": ff, "step": step, "angles": []}
        self._new_iteration = False

    def _learn_feedforward(self, seg: dict[str, Any]) -> None:
        """``φ_{j+1}(k) = φ_j(k) + γ e_j(k+δ)`` on the finished segment (normalised by the
        step for ``memory="step"``)."""
        c = self.config
        angles = np.asarray(seg["angles"])  # θ(0..K): measured before each action, then after
        K = min(len(angles) - 1, len(seg["ref"]))  # actions taken within the segment
        if K < c.delay:
            return
        ref = seg["ref"][:K]
        # e(m) = r(m−1) − θ(m), m = 1..K: the error of the sample after action m−1
        e = ref - angles[1 : K + 1]
        n = K - c.delay + 1  # φ(k) for k = 0..n−1 has its error e(k+δ) = e[k+δ−1]
        upd = c.learning_gain * e[c.delay - 1 : c.delay - 1 + n]
        if c.memory == "step":
            if abs(seg["step"]) < max(c.min_step, 1e-9):
                return
            upd = upd / seg["step"]
        if self.phi.size < n:
            self.phi = np.concatenate([self.phi, np.zeros(n - self.phi.size)])
        self.phi[:n] += upd
        # anti-windup: |u_ff| <= input range (for a step as large as the angle range)
        lim = self._us / max(c.feedforward_gain, 1e-12)
        lim = lim / self._xs if c.memory == "step" else lim
        self.phi = np.clip(self.phi, -lim, lim)

    # ------------------------------------------------------------------ MPC
    def prediction_matrices(self, theta: float, ff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``θ̂ = F + G u_fb`` over the horizon: ``F`` (``Np``, free response with ``u_ff``)
        and ``G`` (``Np x Nc``), the feedback held after ``Nc`` moves."""
        m, c = self.model, self.config
        Np, Nc = c.horizon, c.control_horizon
        F, G = np.empty(Np), np.zeros((Np, Nc))
        th, row = theta, np.zeros(Nc)
        for i in range(Np):
            th = m.a * th + m.b * ff[i] + m.d
            row = m.a * row
            row[min(i, Nc - 1)] += m.b
            F[i], G[i] = th, row
        return F, G

    def _mpc(self, theta: float, r_h: np.ndarray, ff_h: np.ndarray) -> float:
        """The first feedback move ``u_fb(k)``, kPa, of the constrained MPC."""
        c = self.config
        xs, us, Nc = self._xs, self._us, c.control_horizon
        F, G = self.prediction_matrices(theta, ff_h)
        Gn = G * (us / xs)  # normalised: angle / xs per (kPa / us)
        en = (r_h - F) / xs
        prev = np.zeros(Nc)
        prev[0] = self._fb_prev / us
        H = 2.0 * (c.tracking_weight * Gn.T @ Gn + c.du_weight * self._D.T @ self._D)
        f = -2.0 * (c.tracking_weight * Gn.T @ en + c.du_weight * self._D.T @ prev)
        ffn, du = ff_h[:Nc] / us, c.du_max / us
        dff = np.diff(np.concatenate([[self._u_prev / us], ffn]))  # total move at z = 0
        b = np.concatenate([c.u_max / us - ffn, ffn - c.u_min / us, du - dff, du + dff])
        z0 = self._u_prev / us - ffn  # hold the last command: always feasible
        z = solve_qp(H, f, self._A, b, z0)
        return float(z[0] * us)

    def _round(self, u: float) -> float:
        """Round to the valve's resolution within bounds and the rate bound."""
        c, u_prev = self.config, self._u_prev
        lo = max(c.u_min, u_prev - c.du_max)
        hi = min(c.u_max, u_prev + c.du_max)
        u = float(np.clip(u, lo, hi))
        if c.resolution > 0:
            q = np.round(u / c.resolution) * c.resolution
            if q > hi + 1e-9:
                q -= c.resolution
            if q < lo - 1e-9:
                q += c.resolution
            u = float(np.clip(q, lo, hi))
        return u


def build_ilmpc(section: Mapping[str, Any], actuator: Any) -> IlmpcController:
    """Build the controller from a resolved ``controller`` section (incl. ``name``).

    Args:
        section: the config section, e.g. ``conf/controller/ilmpc.yaml`` resolved.
        actuator: anything with ``u_min``, ``u_max``, ``x_min``, ``x_max``.

    Raises:
        ConfigError: naming ``controller.<key>`` for an unknown key or a bad value.
    """
    s = dict(section)
    s.pop("_target_", None)  # the config's import path of this builder
    name = s.pop("name", "ilmpc")
    bounds = ("u_min", "u_max", "x_min", "x_max")
    kinds = {f.name: _KINDS.get(f.name, type(f.default)) for f in fields(IlmpcConfig)}
    kwargs: dict[str, Any] = {}
    for key, value in s.items():
        if key not in kinds or key in bounds:
            expected = sorted(set(kinds) - set(bounds))
            raise ConfigError(f"controller.{key}", f"unknown key (expected one of {expected})")
        optional = key == "du_max" and value is None  # null: the input range
        kwargs[key] = None if optional else _check_type(f"controller.{key}", value, kinds[key])
    edges = {k: float(getattr(actuator, k)) for k in bounds}
    return IlmpcController(IlmpcConfig(**edges, **kwargs), name=str(name))


_KINDS = {"u_min": float, "u_max": float, "x_min": float, "x_max": float, "du_max": float}


def _check_type(key: str, value: Any, kind: type) -> Any:
    """``value`` as ``kind`` (``float``, ``int`` or ``str``), or a ConfigError naming ``key``."""
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a string, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(key, f"expected a number, got {value!r}")
    if kind is int:
        if not np.isfinite(value) or value != int(value):
            raise ConfigError(key, f"expected an integer, got {value!r}")
        return int(value)
    return float(value)
