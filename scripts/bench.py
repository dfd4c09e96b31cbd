"""Compute-time benchmarks: medians of repeats, printed as a table and written to JSON.

    python scripts/bench.py                  # every suite
    python scripts/bench.py --suite run      # whole-run compute of the Fig. 9a/9b workloads
    python scripts/bench.py --repeats 7 --json reports/bench.json

Suites:

* ``run``: PMOLOC on sim A (Table I: 120 initial samples, 10 random steps of 3 s, seed 0),
  M = 12, 120, 1200 -- compute time = model learning + policy search (DESIGN §8), plus the
  run's mean tracking error;
* ``decision``: one PMOLOC action for M x N grid of candidates / data points;
* ``learning``: one hyperparameter re-learning (warm-started, as in the loop) + factorisation
  and a cold first fit, vs N;
* ``sklearn``: the same decision (N = 1200, M = 1200) and the same whole run with a
  hand-written scikit-learn PMOLOC that refits every iteration, as speed-ups (scikit-learn
  comes with MLflow's dependencies).

Timings are wall-clock medians over ``--repeats`` (after a warm-up), so imports and one-time
library initialisation are excluded.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pmoloc.controllers.pmoloc import PmolocConfig, PmolocController  # noqa: E402
from pmoloc.loop import LoopConfig, run_closed_loop  # noqa: E402
from pmoloc.models.gp import GPDynamicsModel  # noqa: E402
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim  # noqa: E402
from pmoloc.references import RandomSteps  # noqa: E402


def a_controller(M: int) -> PmolocController:
    return PmolocController(
        PmolocConfig(u_min=0.0, u_max=120.0, x_min=0.0, x_max=130.0, num_candidates=M)
    )


def random_data(N: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``N`` transitions of sim A under random actions (the loop's initial data)."""
    plant, rng = SoftActuatorSim(ACTUATORS["A"], seed=seed), np.random.default_rng(seed)
    x = plant.reset()
    X, U, Y = np.empty((N, 2)), np.empty((N, 1)), np.empty((N, 2))
    for k in range(N):
        u = float(np.round(rng.uniform(0, 120)))
        y = plant.step(u)
        X[k], U[k], Y[k] = x, u, y
        x = y
    return X, U, Y


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        tic = time.perf_counter()
        fn()
        times.append(time.perf_counter() - tic)
    return statistics.median(times)


def suite_run(repeats: int) -> list[dict]:
    rows = []
    for M in (12, 120, 1200):
        results = []
        for _ in range(repeats + 1):
            plant = SoftActuatorSim(ACTUATORS["A"], seed=0)
            ref = RandomSteps(10, 3.0, 0.0, 130.0, seed=0).segments(0.1)
            results.append(run_closed_loop(plant, a_controller(M), ref, LoopConfig(seed=0)))
        m = [r.metrics for r in results[1:]]  # first run is the warm-up
        rows.append({
            "suite": "run", "case": f"sim A, M={M}",
            "compute_s": statistics.median(x.compute_time_s for x in m),
            "model_s": statistics.median(x.model_time_s for x in m),
            "policy_s": statistics.median(x.policy_time_s for x in m),
            "mean_error_deg": m[0].mean_tracking_error,
        })  # fmt: skip
    return rows


def suite_decision(repeats: int) -> list[dict]:
    rows = []
    for N in (300, 1200):
        X, U, Y = random_data(N)
        for M in (12, 120, 1200):
            ctrl = a_controller(M)
            ctrl.learn(X, U, Y)
            x = X[N // 2]
            t = median_time(lambda: [ctrl.act(x, 60.0) for _ in range(20)], repeats) / 20
            rows.append({"suite": "decision", "case": f"N={N}, M={M}", "time_ms": 1e3 * t})
    return rows


def suite_learning(repeats: int) -> list[dict]:
    rows = []
    for N in (120, 300, 600, 1200):
        X, U, Y = random_data(N + 30)
        model = GPDynamicsModel([0, 0], [130, 120], [0], [120])
        cold = median_time(
            lambda: (setattr(model, "hypers", None), model.fit(X[:N], U[:N], Y[:N])), repeats
        )
        model.fit(X[:N], U[:N], Y[:N])
        warm_start = model.hypers

        def refit() -> None:
            model.hypers = warm_start
            model.fit(X[: N + 30], U[: N + 30], Y[: N + 30])

        warm = median_time(refit, repeats)
        rows.append({"suite": "learning", "case": f"N={N}", "refit_ms": 1e3 * warm,
                     "cold_fit_ms": 1e3 * cold})  # fmt: skip
    return rows


class SklearnPmoloc:
    """PMOLOC as a user would write it by hand with scikit-learn (the reference of suite
    ``sklearn``): one ``GaussianProcessRegressor`` per output, refitted on all data every
    iteration, ``predict(return_std=True)`` over the candidate grid, same cost and virtual
    action as :class:`PmolocController`."""

    name = "sklearn-pmoloc"

    def __init__(self, M: int = 120) -> None:
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

        kernel = ConstantKernel(1.0) * RBF([0.3, 0.3, 0.3]) + WhiteKernel(1e-4)
        self._make = lambda: GaussianProcessRegressor(kernel, normalize_y=True)
        self.scale = np.array([130.0, 120.0, 120.0])
        self.grid = np.linspace(0.0, 120.0, M)
        self.v, self.gps = 0.0, []

    def learn(self, X, U, Y) -> None:
        Z = np.hstack([X, U]) / self.scale
        self.gps = [self._make().fit(Z, (Y[:, e] - X[:, e]) / self.scale[e]) for e in range(2)]

    def begin_iteration(self, reference) -> None:
        pass

    def act(self, x, r):
        from pmoloc.controllers.costs import expected_saturating_cost
        from pmoloc.types import Decision

        Z = np.column_stack([np.full_like(self.grid, x[0]), np.full_like(self.grid, x[1]),
                             self.grid]) / self.scale  # fmt: skip
        mu, sd = self.gps[0].predict(Z, return_std=True)
        cost = expected_saturating_cost(x[0] / 130.0 + mu, sd**2, r / 130.0, 0.1)
        u_opt = float(self.grid[int(np.argmin(cost))])
        u = float(np.clip(np.round(u_opt + 120.0 * self.v), 0.0, 120.0))
        self.v += 0.1 * (r - x[0]) / 130.0
        return Decision(u=u, u_opt=u_opt, v=self.v)


def suite_sklearn(repeats: int) -> list[dict]:
    """The same decision and the same whole run with scikit-learn, as ratios to ours."""
    rows = []
    X, U, Y = random_data(1200)
    ref = SklearnPmoloc(M=1200)
    ref.learn(X, U, Y)
    ours = a_controller(1200)
    ours.learn(X, U, Y)
    x = X[600]
    t_ref = median_time(lambda: ref.act(x, 60.0), repeats)
    t_ours = median_time(lambda: ours.act(x, 60.0), repeats)
    rows.append({"suite": "sklearn", "case": "decision N=1200, M=1200", "sklearn_s": t_ref,
                 "pmoloc_s": t_ours, "speed-up": t_ref / t_ours})  # fmt: skip
    runs = {}
    for name, make in (
        ("sklearn", lambda: SklearnPmoloc(120)),
        ("pmoloc", lambda: a_controller(120)),
    ):
        plant = SoftActuatorSim(ACTUATORS["A"], seed=0)
        segs = RandomSteps(10, 3.0, 0.0, 130.0, seed=0).segments(0.1)
        runs[name] = run_closed_loop(plant, make(), segs, LoopConfig(seed=0)).metrics
    ref_s, ours_s = runs["sklearn"].compute_time_s, runs["pmoloc"].compute_time_s
    rows.append({"suite": "sklearn", "case": "Fig. 9a run (sim A, M=120)", "sklearn_s": ref_s,
                 "pmoloc_s": ours_s, "speed-up": ref_s / ours_s})  # fmt: skip
    return rows


SUITES = {
    "run": suite_run,
    "decision": suite_decision,
    "learning": suite_learning,
    "sklearn": suite_sklearn,
}


def print_table(rows: list[dict]) -> None:
    suites = dict.fromkeys(r["suite"] for r in rows)
    for s in suites:
        sub = [r for r in rows if r["suite"] == s]
        cols = [c for c in sub[0] if c != "suite"]
        print(f"\n## {s}")
        print("| " + " | ".join(cols) + " |")
        print("|" + "---|" * len(cols))
        for r in sub:
            cells = [f"{r[c]:.3f}" if isinstance(r[c], float) else str(r[c]) for c in cols]
            print("| " + " | ".join(cells) + " |")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--suite", choices=[*SUITES, "all"], default="all")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", type=Path, default=ROOT / "reports" / "bench.json")
    args = p.parse_args(argv)
    names = list(SUITES) if args.suite == "all" else [args.suite]
    rows = [row for name in names for row in SUITES[name](args.repeats)]
    print(f"# PMOLOC benchmarks ({platform.processor() or platform.machine()}, "
          f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"median of {args.repeats})")  # fmt: skip
    print_table(rows)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"repeats": args.repeats, "rows": rows}, indent=2))
    print(f"\nwritten to {args.json}")


if __name__ == "__main__":
    main()
