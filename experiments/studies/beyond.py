"""The studies beyond the paper, its future work (Section VI-C): multi-step decisions
(study-horizon), uncertainty propagation over the horizon (study-propagation) and a model
with input history (study-history), each a hypothesis tested over plants and references
(:data:`BEYOND_STUDIES`)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from experiments.figures.deciding import magnitude, primary, slope_primary
from experiments.figures.rows import per_seed, values
from experiments.figures.types import Primary, Rows
from experiments.studies.paper import mean_error_diff
from experiments.studies.study import Budget, Level, Result, SecondClaim, Study
from pmoloc.analysis import stats

# Section VI-C's future work: multi-step decisions, uncertainty propagation, and a
# model with input history. The plants: the three designs, and three variants of A whose
# physics a one-step model of [angle, pressure] captures less well.
PLANTS: tuple[Level, ...] = (
    ("A", ("actuator=A",)),
    ("B", ("actuator=B",)),
    ("C", ("actuator=C",)),
    (
        "A, creep-heavy",
        ("actuator=A", "actuator.physics.creep_fraction=0.3", "actuator.physics.tau_creep=2.0"),
    ),
    (
        "A, strongly hysteretic",
        (
            "actuator=A",
            "actuator.physics.hysteresis_weights=[0.25,0.25,0.25]",
            "actuator.physics.hysteresis_thresholds=[5.0,12.0,25.0]",
        ),
    ),
    (
        "A, slow (τ valve 0.4 s, τ bend 0.3 s)",
        ("actuator=A", "actuator.physics.tau_valve=0.4", "actuator.physics.tau_mech=0.3"),
    ),
    (
        "A, very slow (τ valve 1 s, τ bend 1 s)",
        ("actuator=A", "actuator.physics.tau_valve=1.0", "actuator.physics.tau_mech=1.0"),
    ),
)
TRACKS: tuple[Level, ...] = (
    (
        "sines",
        (
            "reference=varying",
            "reference.num_steps=0",
            "reference.num_sines=4",
            "reference.num_ramps=0",
        ),
    ),
    (
        "ramps",
        (
            "reference=varying",
            "reference.num_steps=0",
            "reference.num_sines=0",
            "reference.num_ramps=6",
        ),
    ),
    ("steps", ("reference=random_steps", "reference.num_steps=6")),
)
HORIZONS = (1, 3, 5, 10)
BASE_SAMPLES, BASE_ELITES = 64, 8  #: conf/controller/pmoloc_mpc.yaml's CEM budget
SCALED_HORIZONS = (3, 10)  #: the horizons also run with the budget scaled with H
HISTORIES = (0, 1, 2)
MPC = ("controller=pmoloc_mpc", "controller.propagation=mean")
FITC = "mm, FITC m=20"  #: moment matching through the GP's sparse approximation


def _over(
    levels: Sequence[float], name: str, key: str, expect: str, log_x: bool
) -> Callable[[Rows], Primary]:
    def test(rows: Rows) -> Primary:
        sub = {f"{name}={v}": rows[f"{name}={v}"] for v in levels}
        side = {"decreasing": "less", "increasing": "greater"}.get(expect, expect)
        return slope_primary("error", sub, key, side, log_x, "mean tracking error (°)")

    return test


def _against_first(levels: Sequence[int], name: str, keys: Sequence[tuple[str, str]]):
    """Paired differences of every level against the first, for each ``(key, what)``."""

    def extra(rows: Rows) -> list[tuple[str, Result]]:
        base = f"{name}={levels[0]}"
        return [
            (
                f"{name}={v} − {base}, {what}",
                stats.paired(values(rows, f"{name}={v}", key), values(rows, base, key)),
            )
            for key, what in keys
            for v in levels[1:]
        ]

    return extra


def _scaled_arm(h: int) -> Level:
    """H steps with CEM's samples and elites ``H ×`` the fixed budget's: the same sequences
    per decision variable (and elite fraction) as H = 1's."""
    return (
        f"H={h}, {h * BASE_SAMPLES} samples",
        (
            *MPC,
            f"controller.horizon={h}",
            f"controller.samples={h * BASE_SAMPLES}",
            f"controller.elites={h * BASE_ELITES}",
        ),
    )


def _scaled_test(rows: Rows) -> Primary:
    """The slope over H = 1 and the budget-scaled arms (in that order in ``rows``)."""
    return slope_primary(
        "error", rows, "mean_tracking_error", "less", True, "mean tracking error (°)"
    )


def ms_per_decision(row: dict) -> float:
    """A run's decision compute per decision, ms (its segments are of equal length: the
    decisions of one iteration are the data rows it added)."""
    its = row.get("iterations") or []
    if len(its) < 2 or row.get("policy_time_s") is None:
        return math.nan
    per_iteration = its[1]["num_data"] - its[0]["num_data"]
    return 1e3 * float(row["policy_time_s"]) / (per_iteration * len(its))


def _costs_more(a: str, b: str) -> Callable[[Rows], Primary]:
    def test(rows: Rows) -> Primary:
        ma, mb = per_seed(rows, a, ms_per_decision), per_seed(rows, b, ms_per_decision)
        return primary(
            "decision_ms",
            f"{a} − {b}, compute per decision (ms), > 0",
            ma - mb,
            "greater",
            magnitude(np.r_[ma, mb]),
        )

    return test


def _model_rmse_lower(rows: Rows) -> Primary:
    a, b = values(rows, "k=2", "model_rmse_deg_mean"), values(rows, "k=0", "model_rmse_deg_mean")
    return primary(
        "model_rmse",
        "k=2 − k=0, model one-step RMSE (°), < 0",
        a - b,
        "less",
        magnitude(np.r_[a, b]),
    )


ERROR_KEYS = (
    ("mean_tracking_error", "mean tracking error (°)"),
    ("final_tracking_error", "final iteration's tracking error (°)"),
    ("overshoot_pct", "overshoot (%, steps)"),
    ("settling_time_s", "settling time (s, steps)"),
)

BEYOND_STUDIES = [
    Study(
        id="study-horizon",
        title="Receding horizon: does deciding H steps ahead track better?",
        claim="a longer horizon tracks better than the one-step decision",
        figures="Section VI-C (future work: multi-step prediction)",
        question="PMOLOC decides one step ahead. `controller=pmoloc_mpc` optimises H pressures "
        "with the "
        "same GP, cost and virtual action (CEM, 64 sequences × 3 iterations, the reference's "
        "future values as targets, the mean trajectory through the GP with each step's "
        "predictive variance in the cost) and applies the first; H = 1 is PMOLOC decision for "
        "decision. A horizon can only help where the next angle does not settle within one "
        "control period (0.1 s): the three designs (valve and bending lags of 0.02-0.04 s), "
        "creep and hysteresis (slow or path-dependent states the model does not see), and "
        "two slow variants of A (lags of 3-4 and of 10 control periods), on sines and ramps "
        "(where the future targets differ from the present one) and random steps (where "
        "overshoot and settling are defined).",
        rows=PLANTS,
        cols=TRACKS,
        row_name="plant",
        col_name="reference",
        arms=tuple((f"H={h}", (*MPC, f"controller.horizon={h}")) for h in HORIZONS),
        test=_over(HORIZONS, "H", "mean_tracking_error", "decreasing", True),
        test_name="slope of mean tracking error (°) per decade of H, < 0",
        unit=" °/decade",
        favourable="less",
        extra=_against_first(HORIZONS, "H", ERROR_KEYS),
        seeds=10,
        beyond=True,
        budget=Budget(
            rows=("A",),
            arms=tuple(_scaled_arm(h) for h in SCALED_HORIZONS),
            fixed=tuple(f"H={h}" for h in SCALED_HORIZONS),
            base_arm="H=1",
            claim="a longer horizon, its search budget scaled with H, tracks better than the "
            "one-step decision",
            test_name="slope of mean tracking error (°) per decade of H over H = 1 and the "
            "budget-scaled H = 3, 10, < 0",
            test=_scaled_test,
            what="The grid keeps CEM at 64 sequences × 3 iterations at every H, so a longer "
            "horizon is also a weaker search (64 sequences for 10 decision variables). These "
            "arms give H = 3 and H = 10 the same sequences per decision variable as H = 1's "
            f"(samples {SCALED_HORIZONS[0] * BASE_SAMPLES} and "
            f"{SCALED_HORIZONS[1] * BASE_SAMPLES}, elites scaled alike, 3 iterations) on "
            "actuator A and the three references; H = 1 is shared with the grid. Their compute "
            "per run is in the compute table; a decision of the scaled H = 10 arm takes longer "
            "than the 0.1 s control period on one core, so it is a budget a rig could not run "
            "in real time.",
        ),
        also=SecondClaim(
            claim="H = 10 costs more compute per decision than H = 1",
            test_name="H=10 − H=1, compute per decision (ms), > 0",
            unit=" ms",
            test=_costs_more("H=10", "H=1"),
        ),
    ),
    Study(
        id="study-propagation",
        title="Uncertainty over the horizon: moment matching, mean, particles",
        claim="propagating the uncertainty by moment matching tracks better than the mean "
        "trajectory",
        figures='Section VI-C (future work: "random sampling may be insufficient for long-term '
        'predictions")',
        question="Over a horizon the predicted state becomes uncertain; moment matching (PILCO's, "
        "the "
        "same code) carries its mean and covariance exactly from step to step, the mean "
        "trajectory ignores the accumulated uncertainty, particles sample it (16 per "
        "sequence). Moment matching through the exact GP costs 3 N × N exponentials per "
        "sequence and step; through its FITC approximation on 20 fitted inducing inputs "
        "(`controller.inducing=20`, pilco-matlab's gp1) 3 × 20 × 20, and the fourth arm asks "
        "whether that approximation changes the closed loop. Uncertainty can only change a "
        "decision where the predicted spread is not small against the cost's width: the "
        "table's σc = 0.1 (13° on A) and a narrow σc = 0.02 (2.6°). H = 3, CEM with 16 "
        "sequences × 2 iterations for all, on A and its very slow variant, where the horizon "
        "matters (study-horizon), tracking sines.",
        rows=(PLANTS[0], PLANTS[-1]),
        cols=(
            ("sines, σc = 0.1", ("controller.sigma_c=0.1",)),
            ("sines, σc = 0.02", ("controller.sigma_c=0.02",)),
        ),
        row_name="plant",
        col_name="reference, cost width",
        arms=(
            *(
                (p, ("controller=pmoloc_mpc", f"controller.propagation={p}"))
                for p in ("mean", "mm", "particles")
            ),
            (
                FITC,
                ("controller=pmoloc_mpc", "controller.propagation=mm", "controller.inducing=20"),
            ),
        ),
        test=mean_error_diff("mm", "mean"),
        test_name="mm − mean, mean tracking error (°), < 0",
        unit="°",
        favourable="less",
        extra=lambda rows: [
            *(
                (
                    f"{a} − {b}, mean tracking error (°)",
                    stats.paired(
                        values(rows, a, "mean_tracking_error"),
                        values(rows, b, "mean_tracking_error"),
                    ),
                )
                for a, b in (("particles", "mean"), (FITC, "mm"))
            ),
            *(
                (
                    f"{a} − mean, compute per decision (ms)",
                    stats.paired(
                        per_seed(rows, a, ms_per_decision), per_seed(rows, "mean", ms_per_decision)
                    ),
                )
                for a in ("mm", FITC)
            ),
        ],
        common=(
            *TRACKS[0][1],
            "controller.horizon=3",
            "controller.samples=16",
            "controller.iterations=2",
        ),
        seeds=10,
        beyond=True,
    ),
    Study(
        id="study-history",
        title="A hysteresis-aware model: the last k angles, pressures and commands",
        claim="a GP with input history (NARX, k past steps) tracks better than the one of [angle, "
        "pressure, u]",
        figures="Section VI-C (the actuators are hysteretic; the model's input is the "
        "present state only)",
        question="Hysteresis and creep make the next angle depend on the path, not only on the "
        "present "
        "angle and pressure. `controller.model.history: k` adds the last k angles, pressures "
        "and commands to the GP's input (PMOLOC, one-step decisions, everything else as "
        "Table I). The model's one-step error on each iteration's new transitions "
        "(`model_rmse_deg`) is reported beside.",
        rows=PLANTS,
        cols=TRACKS,
        row_name="plant",
        col_name="reference",
        arms=tuple(
            (f"k={k}", ("controller=pmoloc", f"controller.model.history={k}")) for k in HISTORIES
        ),
        test=_over(HISTORIES, "k", "mean_tracking_error", "decreasing", False),
        test_name="slope of mean tracking error (°) per step of history, < 0",
        unit=" °/step",
        favourable="less",
        extra=_against_first(
            HISTORIES,
            "k",
            (
                *ERROR_KEYS,
                ("model_rmse_deg_mean", "model one-step RMSE (°)"),
                ("model_time_s", "model learning (s per run)"),
            ),
        ),
        seeds=10,
        beyond=True,
        also=SecondClaim(
            claim="k = 2 lowers the model's one-step error",
            test_name="k=2 − k=0, model one-step RMSE (°), < 0",
            unit="°",
            test=_model_rmse_lower,
        ),
    ),
]
