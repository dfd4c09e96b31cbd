"""The narrow interfaces between plants, controllers and the closed loop.

Vocabulary, used everywhere in the package:

* ``nx = 2`` state dimensions ``x = [angle_deg, pressure_kPa]``;
* ``nu = 1`` control dimension ``u`` (valve pressure command, kPa);
* ``N`` data points, ``M`` candidate actions, ``H`` horizon, ``E = nx`` model outputs.

The loop only knows these protocols; any object with the right methods stands in. The optional
capabilities a plant, controller or model may have are protocols too, tested with
``isinstance`` (see the end of the module).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

ANGLE, PRESSURE = 0, 1  #: indices into the state vector
NX, NU = 2, 1


@runtime_checkable
class Plant(Protocol):
    """A soft actuator driven at a fixed period with a zero-order hold.

    Attributes:
        name: a short human-readable name (``"sim:A"``, ``"serial:/dev/pts/3"``).
        dt: control period in seconds.
    """

    name: str
    dt: float

    def reset(self) -> np.ndarray:
        """Bring the plant to rest (0 kPa) and return the measured state, shape ``(nx,)``."""
        ...

    def step(self, u: float) -> np.ndarray:
        """Apply ``u`` kPa for one period ``dt``; return the measured state ``(nx,)``."""
        ...

    def close(self) -> None:
        """Release the plant (vent, close devices). Idempotent."""
        ...


@runtime_checkable
class Controller(Protocol):
    """A learning controller driven by the closed loop (Algorithm 1).

    Optional capabilities are the protocols below (:class:`OnlineLearner`,
    :class:`ModelBased`, :class:`Configured`).
    """

    name: str

    def learn(self, X: np.ndarray, U: np.ndarray, Y: np.ndarray) -> None:
        """Re-learn from all data: states ``N x nx``, controls ``N x nu``, next states."""
        ...

    def begin_iteration(self, reference: np.ndarray) -> None:
        """Called before each iteration with its reference samples (length ``T``)."""
        ...

    def act(self, x: np.ndarray, r: float) -> Decision:
        """Return the action for state ``x`` (``(nx,)``) and reference angle ``r`` (deg)."""
        ...


@dataclass(frozen=True)
class Decision:
    """One control decision.

    Attributes:
        u: the command applied, kPa (clipped, rounded to the valve's resolution).
        u_opt: the optimiser's action before the virtual action, kPa.
        v: the virtual (iterative-learning) action, kPa.
        expected_cost: the expected cost of ``u_opt`` (NaN where the controller has none).
    """

    u: float
    u_opt: float
    v: float = 0.0
    expected_cost: float = float("nan")


# Optional capabilities. The loop, the runner and the model scores test for each with
# ``isinstance`` (the protocols are runtime-checkable: an object has the capability when it has
# the named members); a plant or controller without one is treated as stated in each.


@runtime_checkable
class RecordedPlant(Protocol):
    """A plant that carries recorded initial data (the GP surrogate's D2).

    Attributes:
        initial_data: ``(X, U, Y)`` transitions (``N x nx``, ``N x nu``, ``N x nx``) the loop
            takes as its initial data instead of random actions, or ``None``.
    """

    initial_data: tuple[np.ndarray, np.ndarray, np.ndarray] | None


@runtime_checkable
class TimedPlant(Protocol):
    """A real-time plant: its steps can be late (a rig). Without it a step is never late.

    Attributes:
        last_late_ms: how late the last step was called after its tick, ms (0: on time).
    """

    last_late_ms: float


@runtime_checkable
class TimingReporter(Protocol):
    """A real-time plant that reports its timing (logged as ``rt_*`` metrics)."""

    def timing_stats(self) -> dict[str, float | int]:
        """Tick jitter and deadline misses of the run so far."""
        ...


@runtime_checkable
class EchoingPlant(Protocol):
    """A plant that says which pressure it applied (NaN in ``u_applied`` without it).

    Attributes:
        last_applied: the pressure applied at the last step, kPa (NaN: unknown).
    """

    last_applied: float


@runtime_checkable
class BoundedPlant(Protocol):
    """A plant with a command range of its own, composed into the loop's cap.

    Attributes:
        u_bounds: ``(u_min, u_max)``, kPa.
    """

    u_bounds: tuple[float, float]


@runtime_checkable
class GuardedPlant(Protocol):
    """A plant that can end in an unsafe state (a rig whose vent was not verified).

    Attributes:
        danger: why the plant is unsafe (a message starting ``DANGER:``), or ``None``.
    """

    danger: str | None


@runtime_checkable
class Configured(Protocol):
    """A controller with a configuration dataclass (see :class:`CommandRange`,
    :class:`OnlineSettings`)."""

    config: object


@runtime_checkable
class CommandRange(Protocol):
    """A controller configuration with its own command range, composed into the loop's cap."""

    u_min: float | None
    u_max: float | None


@runtime_checkable
class OnlineSettings(Protocol):
    """A controller configuration that says whether the model changes within an iteration.

    Attributes:
        online_updates: ``observe`` adds every transition to the model as it arrives (the
            loop then scores each one before it is added); without the setting, ``False``.
    """

    online_updates: bool


@runtime_checkable
class OnlineLearner(Protocol):
    """A controller that is passed every new transition as it happens (timed as learning)."""

    def observe(self, x: np.ndarray, u: float, y: np.ndarray) -> None:
        """The transition ``x --u--> y`` (``(nx,)``, kPa, ``(nx,)``) just measured."""
        ...


@runtime_checkable
class ModelBased(Protocol):
    """A controller that exposes its dynamics model (scored when it is a
    :class:`ProbabilisticModel`).

    Attributes:
        model: the model, or ``None`` before the first fit.
    """

    model: object


@runtime_checkable
class ProbabilisticModel(Protocol):
    """A dynamics model with Gaussian one-step predictions (PMOLOC's and PILCO's GP)."""

    def predict(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predictive means and variances (noise included) of the next states, ``M x nx``
        each, physical units, of ``M x nx`` states and ``M x nu`` controls.

        Raises:
            ModelError: the model is not fitted.
        """
        ...


@runtime_checkable
class LaggedModel(Protocol):
    """A model whose input includes past states and commands (a NARX GP).

    Attributes:
        history: the number of past steps in the input (0: none).
    """

    history: int

    def augment(self, X: np.ndarray, U: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """The model's state inputs of transitions ``X --U--> Y`` in order: each row's state
        followed by its lags, built from the rows before it."""
        ...


@runtime_checkable
class NormalisedModel(Protocol):
    """A model with normalised outputs (the NLPD is expressed in these units).

    Attributes:
        x_scale: ``(nx,)`` the range of each state output.
    """

    x_scale: np.ndarray
