"""The studies of the paper's claims that do not reproduce (fig3b, fig3c, fig9c, fig9d,
fig9e and fig3a): each one's conditions, its deciding test per condition and the tests
reported beside (:data:`PAPER_STUDIES`)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from experiments.figures.deciding import iterations_primary, magnitude, primary, slope_primary
from experiments.figures.protocol import PAPER
from experiments.figures.rows import event_times, values
from experiments.figures.types import Primary, Rows
from experiments.studies.study import Result, SecondClaim, Study
from pmoloc.analysis import stats, verdicts


def _init(n: int, high: float | None) -> tuple[str, ...]:
    """``n`` random initial actions, in ``[0, high]`` kPa (``None``: the full input range)."""
    return (f"loop.num_init_samples={n}",) + (() if high is None else (f"loop.init_high={high}",))


LOW = 70  #: kPa: actuator A's initial actions below it cover 0-60° (Fig. 9e's protocol)
LATENT, TOTAL = "++controller.variance=latent", "++controller.variance=total"
RANDOM, GRID = "++controller.candidates=random", "++controller.candidates=grid"
SURROGATE_RANDOM_INIT = ("plant=gp_surrogate", "plant.init_dataset=null")  # N random actions


def mean_error_diff(a: str, b: str) -> Callable[[Rows], Primary]:
    """The deciding test that ``a`` tracks better than ``b``: their paired mean tracking
    error, < 0."""

    def test(rows: Rows) -> Primary:
        ea, eb = values(rows, a, "mean_tracking_error"), values(rows, b, "mean_tracking_error")
        return primary(
            "error",
            f"{a} − {b}, mean tracking error (°), < 0",
            ea - eb,
            "less",
            magnitude(np.r_[ea, eb]),
        )

    return test


def _cost_extra(rows: Rows) -> list[tuple[str, Result]]:
    return [
        (
            "saturating − quadratic, overshoot (%)",
            stats.paired(
                values(rows, "saturating", "overshoot_pct"),
                values(rows, "quadratic", "overshoot_pct"),
            ),
        )
    ]


SIGMAS = (0.01, 0.1, 1.0)


def _sigma_test(rows: Rows) -> Primary:
    levels = {f"σc={s}": rows[f"σc={s}"] for s in SIGMAS}
    return slope_primary("overshoot", levels, "overshoot_pct", "greater", True, "overshoot (%)")


def _sigma_extra(rows: Rows) -> list[tuple[str, Result]]:
    grid = np.stack([values(rows, f"σc={s}", "mean_tracking_error") for s in SIGMAS])
    return [("mean tracking error (°) vs log10 σc", stats.trend(SIGMAS, grid, None, log_x=True))]


def _lambda_test(rows: Rows) -> Primary:
    a = values(rows, "λ=0.01", "final_tracking_error")
    b = values(rows, "λ=0.1", "final_tracking_error")
    return primary(
        "error",
        "λ=0.01 − λ=0.1, final tracking error (°), > 0",
        a - b,
        "greater",
        magnitude(np.r_[a, b]),
    )


def _lambda_extra(rows: Rows) -> list[tuple[str, Result]]:
    return [
        (
            "λ=0.01 − λ=0.1, mean tracking error (°)",
            stats.paired(
                values(rows, "λ=0.01", "mean_tracking_error"),
                values(rows, "λ=0.1", "mean_tracking_error"),
            ),
        )
    ]


def _ilmpc_test(rows: Rows) -> Primary:
    return iterations_primary(
        "PMOLOC − ILMPC, iterations to ε (first hit), < 0",
        event_times(rows, "PMOLOC", "converged_iteration"),
        event_times(rows, "ILMPC", "converged_iteration"),
        "less",
    )


def _ilmpc_extra(rows: Rows) -> list[tuple[str, Result]]:
    return [
        (
            "PMOLOC − ILMPC, iterations to sustained ε (log-rank)",
            verdicts.logrank_evidence(
                "PMOLOC − ILMPC, iterations to sustained ε",
                *event_times(rows, "PMOLOC", "sustained_iteration"),
                *event_times(rows, "ILMPC", "sustained_iteration"),
                "less",
                1.0,
            ),
        ),
        (
            "PMOLOC − ILMPC, mean tracking error (°)",
            stats.paired(
                values(rows, "PMOLOC", "mean_tracking_error"),
                values(rows, "ILMPC", "mean_tracking_error"),
            ),
        ),
    ]


def _first_last(row: dict) -> tuple[float, float]:
    errs = [it["tracking_error"] for it in row["iterations"]]
    return float(np.mean(errs[-3:])), float(np.mean(errs[:2]))


def _small_data_test(rows: Rows) -> Primary:
    last_first = np.array([_first_last(r) for r in rows["PMOLOC"]])
    return primary(
        "error",
        "mean error of the last three − first two commands (°), < 0",
        last_first[:, 0] - last_first[:, 1],
        "less",
        magnitude(last_first),
    )


def _overshoot_below_5(rows: Rows) -> Primary:
    over = values(rows, "PMOLOC", "overshoot_pct")
    return primary(
        "overshoot", "overshoot of the final step (%) − 5, < 0", over - 5.0, "less", magnitude(over)
    )


def _steps(low: float, high: float, n: int = 8) -> str:
    return "reference.values=[" + ",".join(str(low if k % 2 == 0 else high) for k in range(n)) + "]"


PAPER_STUDIES = [
    Study(
        id="study-cost",
        title="Saturating vs quadratic cost: initial data, variance, candidates",
        claim="the saturating cost tracks better than the quadratic one",
        figures="fig9d",
        question="With dense initial data the one-step predictive variance is nearly the same for "
        "every "
        "candidate, so both expected costs have the argmin of |μ − r| and the two controllers "
        "act alike. The costs differ only where the variance differs between candidates: "
        "little or one-sided initial data (N random actions in the full input range or in "
        "0-70 kPa, i.e. 0-60°), the model's own (latent) variance rather than the total one "
        "with the observation noise, random rather than grid candidates (the paper's), and "
        "the GP surrogate (Section IV), whose sampled noise is larger than the simulator's.",
        rows=(
            ("sim, N=10, 0–60°", _init(10, LOW)),
            ("sim, N=10, full", _init(10, None)),
            ("sim, N=120, full", _init(120, None)),
            ("GP surrogate, N=10, 0–60°", (*SURROGATE_RANDOM_INIT, *_init(10, LOW))),
        ),
        cols=(
            ("latent, random", (LATENT, RANDOM)),
            ("total, random", (TOTAL, RANDOM)),
            ("latent, grid", (LATENT, GRID)),
        ),
        row_name="plant, initial data (N, range)",
        col_name="variance in the cost, candidates",
        arms=(
            ("saturating", ("controller=pmoloc",)),
            ("quadratic", ("controller=pmoloc_quadratic",)),
        ),
        test=mean_error_diff("saturating", "quadratic"),
        test_name="saturating − quadratic, mean tracking error (°), < 0",
        unit="°",
        favourable="less",
        extra=_cost_extra,
        common=("actuator=A",),
        seeds=10,
    ),
    Study(
        id="study-sigma",
        title="The cost width σc: initial data and variance",
        claim="a larger cost width σc gives more overshoot",
        figures="fig3b",
        question="σc only matters when the predictive variance differs between candidates (the "
        "expected saturating cost's dependence on σc is through σc² + s²). The study repeats "
        "Fig. 3b's trend test on the GP surrogate of A with the paper's D2 initial data "
        "(N = 120) and with 10 random initial actions in 0-60°, each with the latent and the "
        "total variance in the cost (random candidates).",
        rows=(
            ("N=10, 0–60°", (*SURROGATE_RANDOM_INIT, *_init(10, LOW))),
            ("N=120 (D2)", ("plant=gp_surrogate",)),
        ),
        cols=(("latent", (LATENT,)), ("total", (TOTAL,))),
        row_name="initial data",
        col_name="variance in the cost",
        arms=tuple((f"σc={s}", (f"controller.sigma_c={s}",)) for s in SIGMAS),
        test=_sigma_test,
        test_name="slope of overshoot (%) per decade of σc, > 0",
        unit=" %/decade",
        favourable="greater",
        extra=_sigma_extra,
        common=("actuator=A", RANDOM),
        seeds=10,
    ),
    Study(
        id="study-lambda",
        title="The virtual-action gain λ: model bias and step size",
        claim="λ = 0.01 misses the reference (larger final error than λ = 0.1)",
        figures="fig3c",
        question="The virtual action corrects the bias of the model online, at the rate λ. Where "
        "the "
        "model has little bias (the GP surrogate: the plant is itself a GP fitted to similar "
        "data) λ cannot matter; the study adds bias the learned one-step model does not "
        "capture: the physical simulator (hysteresis), and its creep tripled (slow dynamics "
        "outside the model's state), at small (55°↔65°) and large (35°↔95°) alternating steps.",
        rows=(
            ("GP surrogate", ("plant=gp_surrogate",)),
            ("simulator", ()),
            ("simulator, 3× creep", ("actuator.physics.creep_fraction=0.18",)),
        ),
        cols=(
            ("steps ±10°", ("reference=steps", _steps(55, 65))),
            ("steps ±60°", ("reference=steps", _steps(35, 95))),
        ),
        row_name="plant (model bias)",
        col_name="reference step size",
        arms=(
            ("λ=0.01", ("controller.error_gain=0.01",)),
            ("λ=0.1", ("controller.error_gain=0.1",)),
        ),
        test=_lambda_test,
        test_name="λ=0.01 − λ=0.1, final tracking error (°), > 0",
        unit="°",
        favourable="greater",
        extra=_lambda_extra,
        common=("actuator=A", *PAPER),
        seeds=10,
    ),
    Study(
        id="study-ilmpc",
        title="PMOLOC vs ILMPC over actuators and fabrication units",
        claim="ILMPC needs more iterations than PMOLOC to reach ε",
        figures="fig9c",
        question="Fig. 9c compares the two on one actuator. The ILMPC baseline is a reconstruction "
        "(its paper is not available), and how many iterations either needs depends on how "
        "well its model fits the actuator: the study repeats the comparison on the three "
        "designs A, B, C, nominal and a fabricated unit (plant.unit=1).",
        rows=(("A", ("actuator=A",)), ("B", ("actuator=B",)), ("C", ("actuator=C",))),
        cols=(("nominal", ()), ("unit 1", ("plant.unit=1",))),
        row_name="actuator",
        col_name="fabrication",
        arms=(("PMOLOC", ("controller=pmoloc", *PAPER)), ("ILMPC", ("controller=ilmpc",))),
        test=_ilmpc_test,
        test_name="PMOLOC − ILMPC, iterations to ε (first hit; censored at run end; log-rank), < 0",
        unit=" iterations",
        favourable="less",
        extra=_ilmpc_extra,
        common=(),
        seeds=10,
    ),
    Study(
        id="study-small-data",
        title="Learning from little data on the GP surrogate: data size, noise",
        claim="the first steps are poor and online learning makes the last ones good (last three "
        "commands tracked better than the first two)",
        figures="fig9e, fig3a",
        question="Fig. 9e starts from 10 samples in 0-60° and expects poor first steps; on the GP "
        "surrogate (Fig. 3a) the plant's sampled noise also drives the overshoot. The study "
        "varies the initial data (N random actions in 0-60°) and the surrogate's noise "
        "(sampled as the paper's protocol, or the GP mean: noise-free), on 8 random steps; "
        "Fig. 3a's overshoot claim is judged on the same runs (the second finding).",
        rows=(("N=10", _init(10, LOW)), ("N=30", _init(30, LOW)), ("N=120", _init(120, LOW))),
        cols=(("sampled noise", ()), ("GP mean (no noise)", ("plant.sample=false",))),
        row_name="initial data (0–60°)",
        col_name="surrogate's noise",
        arms=(("PMOLOC", ()),),
        test=_small_data_test,
        test_name="mean error of the last three − first two commands (°), < 0",
        unit="°",
        favourable="less",
        common=("actuator=A", *SURROGATE_RANDOM_INIT, "reference.num_steps=8", *PAPER),
        also=SecondClaim(
            claim="the final step overshoots by less than 5 % (Fig. 3a; paper: 2.4 %)",
            test_name="overshoot of the final step (%) − 5, < 0",
            unit=" %",
            test=_overshoot_below_5,
        ),
        seeds=10,
    ),
]
