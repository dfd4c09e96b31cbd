"""The narrow interfaces between plants, controllers and the closed loop.

Vocabulary, used everywhere in the package:

* ``nx = 2`` state dimensions ``x = [angle_deg, pressure_kPa]``;
* ``nu = 1`` control dimension ``u`` (valve pressure command, kPa);
* ``N`` data points, ``M`` candidate actions, ``H`` horizon, ``E = nx`` model outputs.

The loop only knows these protocols; any object with the right methods stands in.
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

    A controller may also define ``observe(x, u, y)``: the loop then passes it every new
    transition as it happens (PMOLOC's ``online_updates``); it is timed as model learning.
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
