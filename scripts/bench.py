"""Compute-time benchmarks: medians of repeats, printed as a table and written to JSON.

    python scripts/bench.py                  # every suite
    python scripts/bench.py --suite run      # whole-run compute of the Fig. 9a/9b workloads
    python scripts/bench.py --repeats 7 --json reports/bench.json   # refresh the committed record

Suites:

* ``run``: PMOLOC on sim A (Table I: 120 initial samples, 10 random steps of 3 s, seed 0),
  M = 12, 120, 1200 -- compute time = model learning + policy search (docs/metrics.md), plus the
  run's mean tracking error;
* ``decision``: one PMOLOC action for M x N grid of candidates / data points (N = 5000 with
  the default data budget, and exactly, ``max_points=None``);
* ``learning``: one hyperparameter re-learning (warm-started, as in the loop, 30 new points)
  + factorisation, and a cold first fit, vs N (default data budget and hyperparameter subset);
* ``online``: one hour of simulated online learning (sim A, 36,000 steps, a random step every
  3 s, default configuration): decision and learning latency percentiles, resident memory and
  tracking error per 10-minute window (one run; each window holds 6,000 decisions and 200
  re-learnings). ``--minutes`` shortens it;
* ``budget``: tracking with the data budget against the full-data GP (``max_points=None``)
  on a 5-minute online run (sim A, 100 random steps, 3,120 transitions at the end);
* ``candidates``: whole-run compute on sim A (as ``run``) with random candidates (drawn anew
  each decision) M = 12, 120, 1200 beside the grid M = 120, and one decision vs M (N = 300
  and 1000), random and grid; ratio rows M=1200/M=12 (random) and random/grid at M = 120;
* ``sklearn``: the same decision (N = 1200, M = 1200) and the same whole run with a
  hand-written scikit-learn PMOLOC that refits every iteration, as speed-ups (scikit-learn
  comes with MLflow's dependencies);
* ``pilco``: one PILCO policy evaluation (H = 30 steps of moment matching, the expected cost
  and its gradient in all 302 policy parameters) on N = 120, 200, 300 transitions of sim A
  (the dynamics GP at ``controller=pilco``'s settings, the grid policy), by autograd through
  the torch moment matching (``pilco_mm.propagate``) and by the fused evaluation the policy
  search uses (``pilco_value``); and whole runs of the Fig. 9a workload (sim A, steps 66.3,
  114.6, 25.9, 114.4, 44.3, 56.6) at ``controller=pilco`` and ``controller=pilco_fast``
  (compute time, evaluations, mean tracking error; ``min(repeats, 3)`` runs each);
* ``pilco_search``: one whole PILCO policy search at ``controller=pilco``'s settings (75 line
  searches, 100 grid centres, H = 30; the dynamics GP fitted at its settings on N = 120
  transitions of sim A, as Fig. 9a's first search), from the same initial policy each time:
  wall and CPU time (the median of ``min(repeats, 3)`` searches after a warm-up one),
  evaluations, CPU per evaluation, and the final cost (the same in every repeat);
* ``mpc`` (:mod:`bench_mpc`): one decision of receding-horizon PMOLOC at N = 300, H = 10,
  CEM 64 x 3, for the mean, particles and moment-matching propagations, beside PMOLOC, and one
  moment-matched step of one sequence;
* ``startup`` (:mod:`bench_startup`): in fresh interpreters, ``import pmoloc.runner``, the wall
  time of ``python run.py smoke=true`` and a multirun job's overhead beyond its compute.

Timings are wall-clock medians over ``--repeats`` (after a warm-up), so imports and one-time
library initialisation are excluded -- except in ``startup``, which measures exactly those.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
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
from pmoloc.models.gp import GPConfig, GPDynamicsModel  # noqa: E402
from pmoloc.plants.sim import ACTUATORS, SoftActuatorSim  # noqa: E402
from pmoloc.references import RandomSteps  # noqa: E402

sys.path.insert(0, str(ROOT / "scripts"))
from bench_mpc import suite_mpc  # noqa: E402
from bench_startup import suite_startup  # noqa: E402


def a_controller(
    M: int, model: GPConfig | None = None, candidates: str = "grid"
) -> PmolocController:
    return PmolocController(
        PmolocConfig(
            u_min=0.0,
            u_max=120.0,
            x_min=0.0,
            x_max=130.0,
            num_candidates=M,
            candidates=candidates,
        ),
        model,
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
        rows.append(
            {
                "suite": "run",
                "case": f"sim A, M={M}",
                "compute_s": statistics.median(x.compute_time_s for x in m),
                "model_s": statistics.median(x.model_time_s for x in m),
                "policy_s": statistics.median(x.policy_time_s for x in m),
                "mean_error_deg": m[0].mean_tracking_error,
            }
        )
    return rows


def suite_decision(repeats: int) -> list[dict]:
    rows = []
    cases = [(300, None), (1200, None), (5000, None), (5000, GPConfig(max_points=None))]
    for N, model in cases:
        X, U, Y = random_data(N)
        for M in (12, 120, 1200):
            ctrl = a_controller(M, model)
            ctrl.learn(X, U, Y)
            xs = X[N // 2 : N // 2 + 20]  # a new state each decision, as in a loop (the
            # decision cache keeps the last state's solves: one state repeated would skip them)
            t = median_time(lambda: [ctrl.act(x, 60.0) for x in xs], repeats) / 20
            case = f"N={N}, M={M}" + (" (exact, max_points=None)" if model else "")
            rows.append(
                {
                    "suite": "decision",
                    "case": case,
                    "points": ctrl.model.num_points,
                    "time_ms": 1e3 * t,
                }
            )
    return rows


def suite_candidates(repeats: int) -> list[dict]:
    """Random candidates (drawn anew each decision) against the fixed grid: whole runs on
    sim A as in ``run`` (every case once per round, rounds interleaved so that a slow
    moment of the machine hits all cases alike; median over the rounds after a warm-up
    round), then one decision vs M."""
    cases = [("random", 12), ("random", 120), ("random", 1200), ("grid", 120)]
    metrics: dict[tuple[str, int], list] = {c: [] for c in cases}
    for k in range(repeats + 1):
        for kind, M in cases:
            plant = SoftActuatorSim(ACTUATORS["A"], seed=0)
            ref = RandomSteps(10, 3.0, 0.0, 130.0, seed=0).segments(0.1)
            ctrl = a_controller(M, candidates=kind)
            res = run_closed_loop(plant, ctrl, ref, LoopConfig(seed=0))
            if k:  # round 0 is the warm-up
                metrics[(kind, M)].append(res.metrics)
    rows, compute = [], {}
    for (kind, M), m in metrics.items():
        compute[(kind, M)] = statistics.median(x.compute_time_s for x in m)
        rows.append(
            {
                "suite": "candidates",
                "case": f"run sim A, {kind} M={M}",
                "compute_s": compute[(kind, M)],
                "model_s": statistics.median(x.model_time_s for x in m),
                "policy_s": statistics.median(x.policy_time_s for x in m),
                "decision_ms": float("nan"),
                "mean_error_deg": m[0].mean_tracking_error,
            }
        )
    for label, num, den in (
        ("ratio random M=1200 / random M=12", ("random", 1200), ("random", 12)),
        ("ratio random M=120 / grid M=120", ("random", 120), ("grid", 120)),
    ):
        rows.append(
            {
                "suite": "candidates",
                "case": label,
                "compute_s": compute[num] / compute[den],
                "model_s": float("nan"),
                "policy_s": float("nan"),
                "decision_ms": float("nan"),
                "mean_error_deg": float("nan"),
            }
        )
    for N in (300, 1000):
        X, U, Y = random_data(N)
        for kind, M in [("random", m) for m in (12, 120, 1200, 5000)] + [("grid", 120)]:
            ctrl = a_controller(M, candidates=kind)
            ctrl.learn(X, U, Y)
            xs = X[N // 2 : N // 2 + 20]  # a new state each decision, as in a loop (the
            # decision cache keeps the last state's solves: one state repeated would skip them)
            t = median_time(lambda: [ctrl.act(x, 60.0) for x in xs], repeats) / 20
            rows.append(
                {
                    "suite": "candidates",
                    "case": f"decision N={N}, {kind} M={M}",
                    "compute_s": float("nan"),
                    "model_s": float("nan"),
                    "policy_s": float("nan"),
                    "decision_ms": 1e3 * t,
                    "mean_error_deg": float("nan"),
                }
            )
    return rows


class Timed:
    """A controller wrapper recording the wall time of every ``act`` and ``learn``."""

    def __init__(self, inner) -> None:
        self.inner, self.name = inner, inner.name
        self.act_s: list[float] = []
        self.learn_s: list[float] = []

    def learn(self, X, U, Y) -> None:
        tic = time.perf_counter()
        self.inner.learn(X, U, Y)
        self.learn_s.append(time.perf_counter() - tic)

    def begin_iteration(self, reference) -> None:
        self.inner.begin_iteration(reference)

    def act(self, x, r):
        tic = time.perf_counter()
        d = self.inner.act(x, r)
        self.act_s.append(time.perf_counter() - tic)
        return d


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def suite_online(repeats: int, minutes: float = 60.0, window_min: float = 10.0) -> list[dict]:
    """One long online run; ``repeats`` is unused (each window is its own sample)."""
    steps_per_window = int(round(window_min * 600))
    n_iter = int(round(minutes * 20))  # a step every 3 s
    plant = SoftActuatorSim(ACTUATORS["A"], seed=0)
    ref = RandomSteps(n_iter, 3.0, 0.0, 130.0, seed=0).segments(0.1)
    ctrl = Timed(a_controller(120))
    rss: list[float] = []  # resident memory and GP size after each iteration
    gp_points: list[int] = []

    def sample_memory(res) -> None:
        rss.append(_rss_mb())
        gp_points.append(ctrl.inner.model.num_points)

    tic = time.perf_counter()
    result = run_closed_loop(plant, ctrl, ref, LoopConfig(seed=0), callbacks=[sample_memory])
    wall = time.perf_counter() - tic
    if result.status != "FINISHED":
        raise RuntimeError(f"online run {result.status}: {result.reason}")
    act, learn = np.array(ctrl.act_s), np.array(ctrl.learn_s)
    errors = np.array([r.tracking_error for r in result.iterations])
    points = np.array([r.num_data for r in result.iterations])
    it_per_window = steps_per_window // 30

    def row(case: str, decisions, learning, data: int, points: int, rss_mb: float, err) -> dict:
        return {
            "suite": "online",
            "case": case,
            "decision_p50_ms": 1e3 * np.percentile(decisions, 50),
            "decision_p99_ms": 1e3 * np.percentile(decisions, 99),
            "learning_p50_ms": 1e3 * np.percentile(learning, 50),
            "learning_p99_ms": 1e3 * np.percentile(learning, 99),
            "data": data,
            "gp_points": points,
            "rss_mb": rss_mb,
            "error_deg": float(err.mean()),
        }

    rows = []
    for w in range(int(np.ceil(n_iter / it_per_window))):
        its = slice(w * it_per_window, (w + 1) * it_per_window)
        rows.append(
            row(
                f"{w * window_min:.0f}-{(w + 1) * window_min:.0f} min",
                act[w * steps_per_window : (w + 1) * steps_per_window],
                learn[its],
                int(points[its][-1]),
                max(gp_points[its]),
                max(rss[its]),
                errors[its],
            )
        )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rows.append(
        row(
            f"whole run ({wall:.0f} s wall)",
            act,
            learn,
            int(points[-1]),
            ctrl.inner.model.num_points,
            peak,
            errors,
        )
    )
    # rss_mb: per window the largest resident size after an iteration; whole run: the
    # process's peak (ru_maxrss, which includes any suite run before this one)
    return rows


def suite_learning(repeats: int) -> list[dict]:
    rows = []
    for N in (120, 300, 600, 1200, 5000):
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
        rows.append(
            {
                "suite": "learning",
                "case": f"N={N}",
                "gp_points": model.num_points,
                "refit_ms": 1e3 * warm,
                "cold_fit_ms": 1e3 * cold,
            }
        )
    return rows


def suite_budget(repeats: int, minutes: float = 5.0) -> list[dict]:
    """One run each (``repeats`` unused): the default budget vs all data, same reference."""
    rows = []
    for label, model in (
        ("max_points=1000 (default)", None),
        ("max_points=None (all data)", GPConfig(max_points=None)),
    ):
        n_iter = int(round(minutes * 20))
        plant = SoftActuatorSim(ACTUATORS["A"], seed=1)
        ref = RandomSteps(n_iter, 3.0, 0.0, 130.0, seed=1).segments(0.1)
        ctrl = Timed(a_controller(120, model))
        res = run_closed_loop(plant, ctrl, ref, LoopConfig(seed=1))
        errors = np.array([r.tracking_error for r in res.iterations])
        rows.append(
            {
                "suite": "budget",
                "case": label,
                "gp_points": ctrl.inner.model.num_points,
                "error_deg": float(errors.mean()),
                "error_last_half_deg": float(errors[n_iter // 2 :].mean()),
                "learning_p50_ms": 1e3 * float(np.median(ctrl.learn_s)),
                "learning_max_ms": 1e3 * float(np.max(ctrl.learn_s)),
                "decision_p50_ms": 1e3 * float(np.median(ctrl.act_s)),
            }
        )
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

        Z = (
            np.column_stack(
                [np.full_like(self.grid, x[0]), np.full_like(self.grid, x[1]), self.grid]
            )
            / self.scale
        )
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
    rows.append(
        {
            "suite": "sklearn",
            "case": "decision N=1200, M=1200",
            "sklearn_s": t_ref,
            "pmoloc_s": t_ours,
            "speed-up": t_ref / t_ours,
        }
    )
    runs = {}
    for name, make in (
        ("sklearn", lambda: SklearnPmoloc(120)),
        ("pmoloc", lambda: a_controller(120)),
    ):
        plant = SoftActuatorSim(ACTUATORS["A"], seed=0)
        segs = RandomSteps(10, 3.0, 0.0, 130.0, seed=0).segments(0.1)
        runs[name] = run_closed_loop(plant, make(), segs, LoopConfig(seed=0)).metrics
    ref_s, ours_s = runs["sklearn"].compute_time_s, runs["pmoloc"].compute_time_s
    rows.append(
        {
            "suite": "sklearn",
            "case": "Fig. 9a run (sim A, M=120)",
            "sklearn_s": ref_s,
            "pmoloc_s": ours_s,
            "speed-up": ref_s / ours_s,
        }
    )
    return rows


PILCO_STEPS = [66.3, 114.6, 25.9, 114.4, 44.3, 56.6]  #: the PILCO benchmark's reference steps (deg)


def pilco_experiment(controller: str):
    """The PILCO benchmark workload composed through Hydra: ``python run.py controller=<controller>
    reference=steps 'reference.values=[66.3, ...]'`` (sim A, seed 0)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from pmoloc.config.build import build_experiment

    values = "[" + ",".join(map(str, PILCO_STEPS)) + "]"
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose(
            "config",
            overrides=[f"controller={controller}", "reference=steps", f"reference.values={values}"],
        )
    return build_experiment(OmegaConf.to_container(cfg, resolve=True))


def suite_pilco(repeats: int) -> list[dict]:
    from pmoloc.models.moments import SEPosterior, propagate, saturating_cost

    rows = []
    for N in (120, 200, 300):
        ctrl = pilco_experiment("pilco").controller
        X, U, Y = random_data(N)
        ctrl.learn(X, U, Y)
        c, dyn = ctrl.config, SEPosterior.from_model(ctrl.model)
        m0, S0 = ctrl.initial_distribution(X[-1])
        target = 0.5

        def by_autograd() -> None:
            theta = ctrl.theta.clone().requires_grad_(True)
            pol, m, S, J = ctrl.policy.posterior(theta), m0, S0, 0.0
            for _ in range(c.horizon):
                m, S = propagate(m, S, pol, dyn, c.squash, None)
                J = J + saturating_cost(m, S, target, c.cost_width)
            J.backward()

        def fused() -> None:
            theta = ctrl.theta.clone().requires_grad_(True)
            loss, _ = ctrl.objective(theta, m0, S0, target)
            loss.backward()

        t_ref, t_fused = median_time(by_autograd, repeats), median_time(fused, repeats)
        rows.append(
            {
                "suite": "pilco",
                "case": f"evaluation + gradient, N={N}",
                "autograd_ms": 1e3 * t_ref,
                "fused_ms": 1e3 * t_fused,
                "speed-up": t_ref / t_fused,
            }
        )
    for name in ("pilco", "pilco_fast"):
        runs = []
        for _ in range(min(repeats, 3)):
            ex = pilco_experiment(name)
            res = run_closed_loop(ex.plant, ex.controller, ex.segments, ex.loop)
            evals = sum(h.evaluations for h in ex.controller.history)
            runs.append((res.metrics, evals))
        m = [r[0] for r in runs]
        rows.append(
            {
                "suite": "pilco",
                "case": f"run controller={name}",
                "compute_s": statistics.median(x.compute_time_s for x in m),
                "policy_s": statistics.median(x.policy_time_s for x in m),
                "evaluations": int(statistics.median(r[1] for r in runs)),
                "ms_per_evaluation": 1e3
                * statistics.median(x.policy_time_s / r[1] for x, r in zip(m, runs, strict=True)),
                "mean_error_deg": m[0].mean_tracking_error,
            }
        )
    return rows


def suite_pilco_search(repeats: int, N: int = 120) -> list[dict]:
    from threadpoolctl import threadpool_limits

    results = []
    with threadpool_limits(1, user_api="blas"):  # as a run's process (pmoloc.numerics): the
        ctrl = pilco_experiment("pilco").controller  # fit's rounding depends on the count
        X, U, Y = random_data(N)
        ctrl.learn(X, U, Y)
        theta0, x0 = ctrl.theta.clone(), X[-1]
        for _ in range(min(repeats, 3) + 1):  # the first is the warm-up
            ctrl.theta = theta0.clone()
            tic, cpu = time.perf_counter(), time.process_time()
            out = ctrl.optimise(x0, PILCO_STEPS[0])
            results.append((time.perf_counter() - tic, time.process_time() - cpu, out))
    kept = results[1:]
    if len({r[2].final_cost for r in results}) != 1:
        raise RuntimeError("repeated PILCO searches from one start gave different costs")
    out = kept[0][2]
    cpu_s = statistics.median(r[1] for r in kept)
    return [
        {
            "suite": "pilco_search",
            "case": f"policy search, N={N}, controller=pilco",
            "wall_s": statistics.median(r[0] for r in kept),
            "cpu_s": cpu_s,
            "evaluations": out.evaluations,
            "cpu_ms_per_evaluation": 1e3 * cpu_s / out.evaluations,
            "final_cost": out.final_cost,
        }
    ]


SUITES = {  # "online" first: its peak memory is then the process's (ru_maxrss)
    "online": suite_online,
    "run": suite_run,
    "decision": suite_decision,
    "learning": suite_learning,
    "budget": suite_budget,
    "sklearn": suite_sklearn,
    "candidates": suite_candidates,
    "pilco": suite_pilco,
    "pilco_search": suite_pilco_search,  # one policy search at the baseline's settings
    "mpc": suite_mpc,  # receding-horizon PMOLOC's decision latency
    "startup": suite_startup,  # fresh interpreters: import, smoke run, multirun job overhead
}


def print_table(rows: list[dict]) -> None:
    suites = dict.fromkeys(r["suite"] for r in rows)
    for s in suites:
        sub = [r for r in rows if r["suite"] == s]
        cols = list(dict.fromkeys(c for r in sub for c in r if c != "suite"))
        print(f"\n## {s}")
        print("| " + " | ".join(cols) + " |")
        print("|" + "---|" * len(cols))
        for r in sub:
            cells = [
                f"{r[c]:.3f}" if isinstance(r.get(c), float) else str(r.get(c, "")) for c in cols
            ]
            print("| " + " | ".join(cells) + " |")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--suite", choices=[*SUITES, "all"], default="all")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument(
        "--json",
        type=Path,
        default=ROOT / "outputs" / "bench.json",
        help="where the rows go (reports/bench.json, the committed record, only when asked)",
    )
    p.add_argument("--minutes", type=float, default=60.0, help="length of the online run")
    args = p.parse_args(argv)
    names = list(SUITES) if args.suite == "all" else [args.suite]
    rows = []
    for name in names:
        if name == "online":
            rows += suite_online(args.repeats, args.minutes)
        else:
            rows += SUITES[name](args.repeats)
    print(
        f"# PMOLOC benchmarks ({platform.processor() or platform.machine()}, "
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
        f"median of {args.repeats})"
    )
    print_table(rows)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"repeats": args.repeats, "rows": rows}, indent=2))
    print(f"\nwritten to {args.json}")


if __name__ == "__main__":
    main()
