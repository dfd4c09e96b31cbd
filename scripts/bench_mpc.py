"""Decision latency of receding-horizon PMOLOC (``controller=pmoloc_mpc``).

    python scripts/bench_mpc.py                     # 5 repeats, a table
    python scripts/bench.py --suite mpc             # the same rows in bench.py's table

One decision (``act``) of a controller fitted on ``N`` transitions of sim A under random
actions, median over ``repeats`` decisions (each from a new state), one thread: PMOLOC
(H = 1) beside the MPC at its benchmark setting, H = 10 with CEM over 64 sequences × 3
iterations, for the three propagations, moment matching both through the exact GP and
through its FITC approximation (``controller.inducing``). A moment-matched step costs
``E (E + 1) / 2 = 3`` ``N x N`` exponentials per sequence (``m x m`` with ``m`` inducing
inputs); the two ``mm, one step`` rows time that step for 64 sequences, one
:func:`~pmoloc.models.moments.se_moments_forward` per sequence (PILCO's call) and all in
one :func:`~pmoloc.models.moments.se_moments_batch` (the MPC's). The ``H = 3, CEM 16 × 2``
rows are study-propagation's setting; the ``mean trajectory, H = 2`` rows time one
prediction of ``B`` two-step sequences (a GP prediction and one mean-trajectory step: the
step study-horizon's decisions spend most of their time in, at its 64-sequence and its
640-sample budgets).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pmoloc import numerics  # noqa: E402
from pmoloc.controllers.mpc import MpcConfig, PmolocMpcController  # noqa: E402
from pmoloc.loop import LoopConfig, collect_initial_data  # noqa: E402
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim  # noqa: E402
from pmoloc.results import Dataset, Timeseries  # noqa: E402

BOUNDS = dict(u_min=0.0, u_max=120.0, x_min=0.0, x_max=130.0)


def _data(N: int, seed: int = 0):
    """``N`` transitions of sim A under the loop's random initial actions."""
    data = Dataset()
    config = LoopConfig(num_init_samples=N, seed=seed, init_low=0.0, init_high=120.0)
    collect_initial_data(SoftActuatorSim(ACTUATORS["A"], seed=seed), config, data, Timeseries())
    return data.arrays()


def _decision_ms(ctrl: PmolocMpcController, X: np.ndarray, repeats: int) -> float:
    ctrl.begin_iteration(np.full(100, 60.0))
    ctrl.act(X[0], 60.0)  # warm-up (the decision cache, the moments' posterior)
    times = []
    for k in range(repeats):
        tic = time.perf_counter()
        ctrl.act(X[1 + k], 60.0)
        times.append(time.perf_counter() - tic)
    return 1e3 * statistics.median(times)


def suite_mpc(repeats: int) -> list[dict]:
    """Rows ``suite, case, N, time_ms`` (median decision time)."""
    from pmoloc.models.moments import SEPosterior, se_moments_batch, se_moments_forward

    rows = []
    N = 300
    data = _data(N)
    issue = dict(horizon=10, samples=64, iterations=3)
    cases = [("PMOLOC (H = 1)", dict(horizon=1))]
    cases += [
        (f"H = 10, CEM 64 × 3, {p}", dict(issue, propagation=p)) for p in ("mean", "particles")
    ]
    cases += [("H = 10, CEM 64 × 3, mm (exact GP)", dict(issue, propagation="mm"))]
    cases += [
        (f"H = 10, CEM 64 × 3, mm (FITC, m = {m})", dict(issue, propagation="mm", inducing=m))
        for m in (12, 20)
    ]
    study = dict(horizon=3, samples=16, iterations=2)
    cases += [
        (f"H = 3, CEM 16 × 2, {p}", dict(study, propagation=p)) for p in ("mean", "particles", "mm")
    ]
    cases += [("H = 3, CEM 16 × 2, mm (FITC, m = 20)", dict(study, propagation="mm", inducing=20))]
    for label, options in cases:
        ctrl = PmolocMpcController(MpcConfig(**BOUNDS, **options))
        ctrl.learn(*data)
        exact = options.get("propagation") == "mm" and "inducing" not in options
        reps = max(3, repeats // 2) if exact else repeats
        rows.append(
            {
                "suite": "mpc",
                "case": label,
                "N": ctrl.model.num_points,
                "time_ms": _decision_ms(ctrl, data[0], reps),
            }
        )
    rng = np.random.default_rng(0)
    mean_ctrl = PmolocMpcController(MpcConfig(**BOUNDS, horizon=2, propagation="mean"))
    mean_ctrl.learn(*data)
    for B in (66, 640):
        U = rng.uniform(0.0, 120.0, (B, 2))
        list(mean_ctrl.predict_trajectory(data[0][0], U, (0, 1)))  # warm-up: the cache
        times = []
        for k in range(max(repeats, 5) * 4):
            tic = time.perf_counter()
            list(mean_ctrl.predict_trajectory(data[0][1 + k % 50], U, (0, 1)))
            times.append(time.perf_counter() - tic)
        rows.append(
            {
                "suite": "mpc",
                "case": f"mean trajectory, H = 2, B = {B}",
                "N": N,
                "time_ms": 1e3 * statistics.median(times),
            }
        )
    post = SEPosterior.from_model(ctrl.model)
    X, beta, pre = post.inputs.numpy(), post.beta.numpy(), post.pre
    m = np.column_stack([rng.uniform(0.2, 0.8, (64, 2)), rng.uniform(0, 1, 64)])
    S = np.zeros((64, 3, 3))
    S[:, :2, :2] = [[1e-3, 5e-4], [5e-4, 2e-3]]

    def looped():
        return [se_moments_forward(m[b], S[b], X, beta, pre) for b in range(64)]

    for label, step in (
        ("mm, one step of 64 sequences, looped", looped),
        ("mm, one step of 64 sequences, batched", lambda: se_moments_batch(m, S, X, beta, pre)),
    ):
        times = []
        for _ in range(max(repeats, 5)):
            tic = time.perf_counter()
            step()
            times.append(time.perf_counter() - tic)
        rows.append(
            {"suite": "mpc", "case": label, "N": N, "time_ms": 1e3 * statistics.median(times)}
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    numerics.use_threads(1)  # torch and the BLAS on one thread, as a run's process
    rows = suite_mpc(args.repeats)
    width = max(len(r["case"]) for r in rows)
    print(f"{'case':<{width}}  {'N':>4}  {'decision (ms)':>13}")
    for r in rows:
        print(f"{r['case']:<{width}}  {r['N']:>4}  {r['time_ms']:>13.2f}")


if __name__ == "__main__":
    main()
