"""The paper's central claim: the same controller, untuned, learns actuators it has never seen.

Random designs far from A/B/C (pressure range 40-250 kPa, 40-200 deg, convex to saturating
curves, 1-3 hysteresis operators, slow or fast mechanics, creep, noisy sensors) are run with
PMOLOC's defaults. Every run must finish (no Cholesky failure, no collapsed fit) and track.
"""

from __future__ import annotations

import numpy as np
import pytest

from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController
from pmoloc.loop import LoopConfig, run_closed_loop
from pmoloc.plants.sim import ActuatorPhysics, SoftActuatorSim
from pmoloc.references import RandomSteps


def random_design(k: int) -> ActuatorPhysics:
    r = np.random.default_rng(1000 + k)
    p_max, n = float(r.uniform(40, 250)), int(r.integers(1, 4))
    return ActuatorPhysics(
        p_max=p_max,
        p0=float(r.uniform(0, 0.3 * p_max)),
        theta_max=float(r.uniform(40, 200)),
        curve=float(r.uniform(-2, 2)),
        hysteresis_thresholds=tuple(sorted(r.uniform(1, 0.2 * p_max, n))),
        hysteresis_weights=tuple(r.uniform(0.02, 0.25 / n, n)),
        tau_valve=float(r.uniform(0.01, 0.1)),
        tau_mech=float(r.uniform(0.01, 0.3)),
        creep_fraction=float(r.uniform(0, 0.2)),
        tau_creep=float(r.uniform(0.3, 5)),
        angle_noise=float(r.uniform(0.05, 1.0)),
        pressure_noise=float(r.uniform(0.05, 1.0)),
    )


@pytest.mark.parametrize("k", range(6))
def test_untuned_pmoloc_learns_a_random_design(k: int) -> None:
    physics = random_design(k)
    u_max = float(np.floor(physics.p_max))
    plant = SoftActuatorSim(physics, seed=k)
    lo, hi = plant.static_angle(0.0), plant.static_angle(u_max)
    x_max = float(np.ceil(1.05 * hi))
    ctrl = PmolocController(
        PmolocConfig(u_min=0, u_max=u_max, x_min=0, x_max=x_max, num_candidates=int(u_max))
    )
    ref = RandomSteps(6, 3.0, lo + 0.1 * (hi - lo), lo + 0.9 * (hi - lo), seed=k)
    loop = LoopConfig(num_init_samples=int(u_max), init_high=u_max, seed=k)
    res = run_closed_loop(plant, ctrl, ref.segments(0.1), loop)
    assert res.status == "FINISHED", res.reason
    errors = np.array([r.tracking_error for r in res.iterations])
    assert np.isfinite(errors).all()
    assert res.metrics.mean_tracking_error < 0.08 * (hi - lo), (errors, hi - lo)
    # the fit did not collapse: noise above its floor, lengthscales inside the curb
    m = ctrl.model
    assert (m.noise_var.numpy() >= m.config.noise_floor).all()
    spread = np.exp(m.objective.log_spread.numpy())
    ratio = m.lengthscales.numpy() / spread
    assert (ratio < m.config.lengthscale_curb).all() and (
        ratio > 1 / m.config.lengthscale_curb
    ).all()
    assert np.isfinite(m.last_nll)
