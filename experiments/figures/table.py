"""The paper's figures (:data:`FIGURES`): each one's runs (a label and Hydra overrides on
top of ``conf/config.yaml``), seeds, the paper's numbers, how to draw it and its claim."""

from __future__ import annotations

from collections.abc import Sequence

from experiments.figures.comparisons import claim_better, claim_candidates, claim_iterations
from experiments.figures.learning import claim_fig9e, claim_learning
from experiments.figures.protocol import (
    FIG3A_NOISE_FREE,
    FIG9E,
    FIG9E_STEPS,
    FIXED_PASS,
    FIXED_STEPS,
    NO_LEARNING,
    PAPER,
    PAPER_SAYS,
)
from experiments.figures.steps import claim_fig3a, claim_fig7, claim_fig8, claim_lambda, claim_sigma
from experiments.figures.types import Figure


def steps_reference(steps: Sequence[float]) -> tuple[str, str]:
    """The overrides of a fixed step reference (conf/reference/steps.yaml)."""
    return ("reference=steps", f"reference.values=[{','.join(f'{v:g}' for v in steps)}]")


FROZEN = ("loop.learn=false",)


PILCO_J = "PILCO, objective J (pilco-matlab's value.m)"
PILCO_FAST = "PILCO, fast settings (not a baseline)"
SIM_A = ("actuator=A",)
SURROGATE_A = ("actuator=A", "plant=gp_surrogate")  # Section IV: the GP "true model" from D1
FIGURES: dict[str, Figure] = {
    f.id: f
    for f in [
        Figure(
            "fig3a",
            "Simulation (GP surrogate of A), Table I",
            (("PMOLOC", ()), (FIG3A_NOISE_FREE, ("plant.sample=false",))),
            (*SURROGATE_A, *PAPER),
            seeds=20,
            seeds_why="20: at 10 seeds only some runs have a converged step to measure (the "
            "rest are counted by reason); twice the seeds for as many measured steps",
            paper={"PMOLOC": {"settling_time_s": 1.0, "overshoot_pct": 2.4}},
            claim=claim_fig3a,
        ),
        Figure(
            "fig3b",
            "Effect of the cost width σc",
            tuple((f"σc={s}", (f"controller.sigma_c={s}",)) for s in (0.01, 0.05, 0.1, 0.3, 1.0)),
            (*SURROGATE_A, *PAPER),
            claim=claim_sigma,
        ),
        Figure(
            "fig3c",
            "Effect of the virtual-action gain λ",
            tuple((f"λ={g}", (f"controller.error_gain={g}",)) for g in (0.01, 0.1, 0.3)),
            (*SURROGATE_A, *PAPER),
            seeds=30,
            seeds_why="30: a 2-seed pilot's power analysis asked for 15 (steady-state error) and "
            "34 (the overshoot slope) for 80 % power at the SESOI; the no-overshoot part's "
            "pilot mean (+17 points over its bound) is far outside the SESOI, where no "
            "affordable n tests equivalence",
            claim=claim_lambda,
        ),
        Figure(
            "fig5",
            "Actuators A, B, C (Fig. 5d/e/f)",
            tuple(
                (f"{d}{arm}", (f"actuator={d}", *frozen))
                for d in "ABC"
                for arm, frozen in (("", ()), (NO_LEARNING, FROZEN))
            ),
            (*steps_reference(FIXED_STEPS), *PAPER),
            paper={
                "A": {"rise_time_s": 0.1, "settling_time_s": 1.5, "overshoot_pct": 4.5},
                "B": {"rise_time_s": 0.1, "settling_time_s": 2.0, "overshoot_pct": 5.0},
                "C": {"rise_time_s": 0.1, "settling_time_s": 1.5, "overshoot_pct": 0.2},
            },
            layout="panels",
            seeds=20,
            seeds_why="20: a 2-seed pilot's power analysis asked for 11, 10 and 15 seeds "
            "(A, B, C) for 80 % power at the 0.5° SESOI",
            claim=claim_learning(PAPER_SAYS["fig5"], "design", len(FIXED_PASS), len(FIXED_PASS)),
        ),
        Figure(
            "fig6",
            "Three fabricated units of design A",
            tuple(
                (f"unit {u}{arm}", (f"plant.unit={u}", *frozen))
                for u in (0, 1, 2)
                for arm, frozen in (("", ()), (NO_LEARNING, FROZEN))
            ),
            (*SIM_A, *steps_reference(FIXED_STEPS), *PAPER),
            seeds=34,
            seeds_why="34: a 2-seed pilot's power analysis asked for 14, 18 and 34 seeds "
            "(units 0, 1, 2) for 80 % power at the 0.5° SESOI",
            claim=claim_learning(PAPER_SAYS["fig6"], "unit", len(FIXED_PASS), len(FIXED_PASS)),
        ),
        Figure(
            "fig7",
            "Varying reference on actuator C",
            (("C varying", ()),),
            ("actuator=C", "reference=varying", *PAPER),
            claim=claim_fig7,
        ),
        Figure(
            "fig8",
            "Actuator A blocked at 30°",
            (("blocked at 30°", ()),),
            (
                "actuator=A",
                "plant.block_angle=30",
                "reference=steps",
                "reference.values=[50,70,50,70,50,70]",
                *PAPER,
            ),
            claim=claim_fig8,
            plot={"pressure": True, "blocked_above": 30.0},
        ),
        # PILCO at pilco-matlab's settings, as the paper ran it, decides (conf/controller/
        # pilco.yaml); beside it, pilco-matlab's own objective J (the default minimises
        # -log(H - J), the same minimisers) and controller=pilco_fast (10 evaluations per
        # search, much weaker).
        Figure(
            "fig9a",
            "PMOLOC vs PILCO",
            (
                ("PMOLOC", ("controller=pmoloc", *PAPER)),
                ("PILCO", ("controller=pilco",)),
                (PILCO_J, ("controller=pilco", "controller.objective=linear")),
                (PILCO_FAST, ("controller=pilco_fast",)),
            ),
            SIM_A,
            paper={
                "PMOLOC": {"mean_tracking_error": 3.59, "compute_time_s": 2.61},
                "PILCO": {"mean_tracking_error": 10.18, "compute_time_s": 32.96},
            },
            claim=claim_better(
                "PMOLOC",
                "PILCO",
                extra=(PILCO_J, PILCO_FAST),
                paper=PAPER_SAYS["fig9a"],
                note=(
                    "The comparison uses PILCO at pilco-matlab's settings (controller=pilco: "
                    "minimize.m's 75 line searches per reference step, a 10 x 10 grid of centres "
                    "with lengthscale 0.15, train.m's 300 iterations per fit with hypCurb on the "
                    "full NLML, no binding noise floor), minimising -log(H - J), which has J's "
                    "minimisers and keeps a gradient where J saturates at H. The row 'objective "
                    "J' minimises J itself, as pilco-matlab does; 'fast settings' is "
                    "controller=pilco_fast (10 evaluations per search), never the baseline."
                ),
            ),
        ),
        # The paper's random candidates decide; the grid rows are the project's variant.
        Figure(
            "fig9b",
            "Number of candidate actions M",
            tuple(
                (
                    f"M={m}, {kind}",
                    (f"controller.num_candidates={m}", f"++controller.candidates={kind}"),
                )
                for kind in ("random", "grid")
                for m in (12, 120, 1200)
            ),
            (*SIM_A, "++controller.variance=latent"),
            paper={
                "M=12, random": {"mean_tracking_error": 10.09, "compute_time_s": 0.65},
                "M=120, random": {"mean_tracking_error": 3.59, "compute_time_s": 2.61},
                "M=1200, random": {"mean_tracking_error": 2.42, "compute_time_s": 24.47},
            },
            claim=claim_candidates,
        ),
        Figure(
            "fig9c",
            "PMOLOC vs ILMPC",
            (
                ("PMOLOC", ("controller=pmoloc", *PAPER)),
                ("ILMPC (reconstruction)", ("controller=ilmpc",)),
            ),
            SIM_A,
            claim=claim_iterations,
        ),
        Figure(
            "fig9d",
            "Saturating vs quadratic cost",
            (
                ("saturating", ("controller=pmoloc",)),
                ("quadratic", ("controller=pmoloc_quadratic",)),
            ),
            (*SIM_A, *PAPER),
            claim=claim_better(
                "saturating",
                "quadratic",
                note=(
                    "for one-step decisions with the same predictive variance for every candidate, "
                    "both expected costs rank candidates by |μ − r|: the two controllers then "
                    "decide alike by construction, and a null result is the method's, not noise."
                ),
                paper=PAPER_SAYS["fig9d"],
            ),
        ),
        Figure(
            "fig9e",
            "Online learning from 10 samples in 0-60°",
            tuple(
                (f"{FIG9E}{arm}", ("loop.num_init_samples=10", "loop.init_high=70", *frozen))
                for arm, frozen in (("", ()), (NO_LEARNING, FROZEN))
            ),
            ("actuator=A", *steps_reference(FIG9E_STEPS), *PAPER),
            seeds=31,
            seeds_why="31: a 2-seed pilot's power analysis asked for 31 for 80 % power at the "
            "0.5° SESOI",
            claim=claim_fig9e,
        ),
    ]
}
