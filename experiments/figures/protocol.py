"""The paper's protocol and words: what its PMOLOC runs override (:data:`PAPER`), the fixed
references of fig5, fig6 and fig9e, the labels shared by a figure's claim and its runs, and
the paper's result each claim tests (:data:`PAPER_SAYS`, shown beside the tested claim)."""

from __future__ import annotations

#: the paper's protocol for PMOLOC runs: M random candidates per decision (seeded; Section III
#: "M candidate actions are randomly generated") and the latent variance in the expected cost
#: (eqs. 4-5 are PILCO's, whose predictive variance is the latent function's). Only on
#: PMOLOC runs: the PILCO and ILMPC configs have neither key.
PAPER = ("++controller.candidates=random", "++controller.variance=latent")
NO_LEARNING = ", no learning"  #: the suffix of a run's frozen-model arm (loop.learn=false)
FIG3A_NOISE_FREE = "PMOLOC, noise-free surrogate"
FIG9E = "10 samples in 0-60°"

#: fig5/fig6's one reference: five targets spread over the range every design reaches (A's
#: 0-130°: 127° at 120 kPa; B, C reach 160°), small and large steps up and down, run twice
#: so that the last pass repeats the first's targets in order
FIXED_PASS = (20.0, 95.0, 50.0, 110.0, 70.0)
FIXED_STEPS = FIXED_PASS * 2
FIXED_NOTE = (
    f"{', '.join(f'{v:g}' for v in FIXED_PASS)}° twice (10 steps of 3 s; the paper does "
    "not give its targets: a fixed set spread over the range all three designs reach)"
)
#: fig9e's reference: two targets beyond the initial data's range, alternating
FIG9E_TARGETS = (110.0, 80.0)
FIG9E_STEPS = FIG9E_TARGETS * 4


#: the paper's result each figure's claim tests, in the paper's terms (the reports show it
#: beside the tested claim)
PAPER_SAYS: dict[str, str] = {
    "fig3a": (
        'Table I / Fig. 3a: "At the final step command (24s∼27s) when desired tracking '
        'performance was achieved, … the settling time was 1 second and overshoot was 2.4%."'
    ),
    "fig3b": "Fig. 3b: a larger σc gives more overshoot and oscillation; σc = 0.1 was chosen.",
    "fig3c": (
        'Fig. 3c: "actual states have no overshoot but cannot achieve reference points at '
        "λ = 0.01. Meanwhile, fast response but obvious overshoot and oscillation occur at "
        'λ = 0.3."'
    ),
    "fig5": (
        'Fig. 5: "the tracking performance improved iteratively" (A), "improves gradually" '
        "(C), until the desired performance is achieved; final step: A rise 0.1 s, settle "
        "1.5 s, overshoot 4.5 %; B 0.1 s, 2 s, 5.0 %; C 0.1 s, 1.5 s, 0.2 %."
    ),
    "fig6": (
        'Fig. 6: three units of design A "controlled to follow the same reference trajectory" '
        'with the same parameters: "all three soft actuators could gradually achieve '
        'satisfactory tracking performance as online learning progressed".'
    ),
    "fig7": (
        "Fig. 7: satisfactory tracking of a varying reference (steps, sines, ramps) on actuator C."
    ),
    "fig8": "Fig. 8: blocked at 30°, the actuator still reaches both 50° and 70°.",
    "fig9a": (
        "Fig. 9a: mean tracking error 3.59° (PMOLOC) vs 10.18° (PILCO); compute 2.61 s vs 32.96 s."
    ),
    "fig9b": (
        "Fig. 9b: error 10.09°, 3.59°, 2.42° and compute 0.65 s, 2.61 s, 24.47 s at M = 12, 120, "
        "1200."
    ),
    "fig9c": "Fig. 9c: ILMPC needs more iterations than PMOLOC for a similar error.",
    "fig9d": "Fig. 9d: the saturating cost tracks better than the quadratic one.",
    "fig9e": (
        'Fig. 9e: from 10 samples in 0–60°, "the controller initially showed a poor tracking '
        "performance at starting step commands (0∼6s) … Then the tracking performance was "
        'significantly improved in the last iterations (15s∼24s)".'
    ),
}
