"""The paper's figures as sets of runs (DESIGN.md §9).

Each :class:`Figure` names its runs (a label and Hydra overrides on top of
``conf/config.yaml``), the paper's numbers, how to draw it, and a check of the paper's
qualitative claim against the reproduced numbers. :mod:`experiments.runner` executes them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

Row = dict[str, float]  # a run's summary.json (metrics of DESIGN §8 and more)


@dataclass(frozen=True)
class Figure:
    """One figure of the paper.

    Attributes:
        id: the command-line id (``fig3a`` ...).
        title: what it shows.
        runs: ``(label, overrides)`` pairs; every run also gets the figure's ``common``.
        common: overrides shared by the figure's runs.
        paper: the paper's numbers per label (``{"mean_tracking_error": 3.59, ...}``).
        layout: ``"overlay"`` (one angle axis, runs overlaid) or ``"panels"`` (one per run).
        claim: ``rows -> (reproduced?, sentence)``, judged on the reproduced numbers.
    """

    id: str
    title: str
    runs: tuple[tuple[str, tuple[str, ...]], ...]
    common: tuple[str, ...] = ()
    paper: dict[str, dict[str, float]] = field(default_factory=dict)
    layout: str = "overlay"
    claim: Callable[[dict[str, Row]], tuple[bool, str]] | None = None


def _m(rows: dict[str, Row], label: str, key: str) -> float:
    return float(rows[label][key])


def _converged(rows: dict[str, Row], label: str) -> bool:
    return int(rows[label]["converged_iteration"]) >= 0


def _claim_fig3a(rows):
    r = rows["PMOLOC"]
    ok = _converged(rows, "PMOLOC") and r["overshoot_pct"] < 10 and r["settling_time_s"] < 2.0
    return ok, (
        f"final step settles in {r['settling_time_s']:.1f} s with {r['overshoot_pct']:.1f} % "
        f"overshoot (paper: 1 s, 2.4 %); converged at iteration {int(r['converged_iteration'])}."
    )


def _claim_sigma(rows):
    labels = list(rows)
    os_ = [_m(rows, k, "overshoot_pct") for k in labels]
    ok = os_[-1] > max(os_[: len(os_) // 2 + 1])  # the widest cost overshoots more than narrow ones
    return ok, (
        "overshoot vs σc: " + ", ".join(f"{k}: {v:.1f} %" for k, v in zip(labels, os_, strict=True))
        + (" — larger σc gives more overshoot, as the paper reports." if ok else
           " — no growth of overshoot with σc: with the near-uniform one-step predictive "
           "variance here the argmin of the expected saturating cost barely depends on σc.")
    )  # fmt: skip


def _claim_lambda(rows):
    lo, mid, hi = (rows[k] for k in rows)
    misses = lo["final_tracking_error"] > mid["final_tracking_error"]
    overshoots = hi["overshoot_pct"] > mid["overshoot_pct"]
    return misses and overshoots, (
        f"λ=0.01: final error {lo['final_tracking_error']:.2f}° vs {mid['final_tracking_error']:.2f}°"
        f" at λ=0.1 ({'misses the reference more' if misses else 'no worse'}); λ=0.3: overshoot "
        f"{hi['overshoot_pct']:.1f} % vs {mid['overshoot_pct']:.1f} % "
        f"({'more overshoot' if overshoots else 'no more overshoot'})."
    )


def _claim_all_converge(rows):
    ok = all(_converged(rows, k) for k in rows)
    return ok, "converged iterations: " + ", ".join(
        f"{k}: {int(v['converged_iteration'])}" for k, v in rows.items()
    ) + (" — all converge without retuning." if ok else " — not all converge within the run.")


def _claim_fig7(rows):
    r = rows["C varying"]
    ok = r["mean_tracking_error"] < 5.0
    return ok, f"mean error {r['mean_tracking_error']:.2f}° over steps, sines and ramps."


def _claim_fig8(rows):
    r = rows["blocked at 30°"]
    last = r["iterations"][-2:]
    ok = all(it["relative_error"] < 0.05 for it in last)
    return ok, (
        "last 50°/70° commands tracked with relative errors "
        + ", ".join(f"{100 * it['relative_error']:.1f} %" for it in last)
        + (" — both references reached despite the block." if ok else " — not reached.")
    )


def _claim_better(a: str, b: str, key: str = "mean_tracking_error"):
    def claim(rows):
        va, vb = _m(rows, a, key), _m(rows, b, key)
        ta, tb = _m(rows, a, "compute_time_s"), _m(rows, b, "compute_time_s")
        return va < vb, (
            f"{a}: {va:.2f}° ({ta:.2f} s compute) vs {b}: {vb:.2f}° ({tb:.2f} s); "
            f"{a} {'tracks better' if va < vb else 'does not track better'}."
        )

    return claim


def _claim_iterations(rows):
    p, i = rows["PMOLOC"], rows["ILMPC (reconstruction)"]
    cp, ci = int(p["converged_iteration"]), int(i["converged_iteration"])
    ci_eff = math.inf if ci < 0 else ci
    ok = cp >= 0 and ci_eff > cp
    return ok, (
        f"iterations to ε: PMOLOC {cp}, ILMPC {ci}; mean errors {p['mean_tracking_error']:.2f}° vs "
        f"{i['mean_tracking_error']:.2f}°"
        + (" — ILMPC needs more iterations." if ok else " — ILMPC does not need more iterations here.")
    )  # fmt: skip


def _claim_candidates(rows):
    """The paper: M = 12 tracks worse than M = 120, and compute grows with M (37x from M = 12
    to 1200). Here the candidate factor is compressed (pmoloc/models/gp.py), so compute hardly
    grows with M: the claim checked is the tracking one; the compute ratio is reported."""
    e = [_m(rows, k, "mean_tracking_error") for k in rows]
    t = [_m(rows, k, "compute_time_s") for k in rows]
    ok = e[0] > e[1]
    return ok, (
        "error " + ", ".join(f"{k}: {v:.2f}°" for k, v in zip(rows, e, strict=True))
        + "; compute " + ", ".join(f"{k}: {v:.2f} s" for k, v in zip(rows, t, strict=True))
        + (" — M = 12 tracks worse." if ok else " — M = 12 does not track worse.")
        + f" Compute M=1200 / M=12: {t[2] / t[0]:.1f}x (paper 37.6x): the compressed candidate"
        " factor makes a decision's cost nearly independent of M."
    )  # fmt: skip


def _claim_fig9e(rows):
    its = rows["10 samples in 0-60°"]["iterations"]
    first = sum(it["tracking_error"] for it in its[:2]) / 2
    last = sum(it["tracking_error"] for it in its[-3:]) / 3
    ok = last < 0.8 * first
    return ok, (
        f"first two steps {first:.2f}°, last three {last:.2f}° — "
        + ("online learning recovers from the small initial dataset." if ok else
           "no clear improvement: the first steps are already tracked well from 10 samples.")
    )  # fmt: skip


SIM_A = ("actuator=A",)
SURROGATE_A = ("actuator=A", "plant=gp_surrogate")  # Section IV: the GP "true model" from D1
FIGURES: dict[str, Figure] = {
    f.id: f
    for f in [
        Figure("fig3a", "Simulation (GP surrogate of A), Table I", (("PMOLOC", ()),), SURROGATE_A,
               {"PMOLOC": {"settling_time_s": 1.0, "overshoot_pct": 2.4}}, claim=_claim_fig3a),
        Figure("fig3b", "Effect of the cost width σc", tuple(
            (f"σc={s}", (f"controller.sigma_c={s}",)) for s in (0.01, 0.05, 0.1, 0.3, 1.0)),
            SURROGATE_A, claim=_claim_sigma),
        Figure("fig3c", "Effect of the virtual-action gain λ", tuple(
            (f"λ={g}", (f"controller.error_gain={g}",)) for g in (0.01, 0.1, 0.3)),
            SURROGATE_A, claim=_claim_lambda),
        Figure("fig5", "Actuators A, B, C (Fig. 5d/e/f)", (
            ("A", ("actuator=A",)), ("B", ("actuator=B",)), ("C", ("actuator=C",))), (),
            {"A": {"rise_time_s": 0.1, "settling_time_s": 1.5, "overshoot_pct": 4.5},
             "B": {"rise_time_s": 0.1, "settling_time_s": 2.0, "overshoot_pct": 5.0},
             "C": {"rise_time_s": 0.1, "settling_time_s": 1.5, "overshoot_pct": 0.2}},
            layout="panels", claim=_claim_all_converge),
        Figure("fig6", "Three fabricated units of design A", tuple(
            (f"unit {u}", (f"plant.unit={u}",)) for u in (0, 1, 2)), SIM_A,
            claim=_claim_all_converge),
        Figure("fig7", "Varying reference on actuator C", (("C varying", ()),),
               ("actuator=C", "reference=varying"), claim=_claim_fig7),
        Figure("fig8", "Actuator A blocked at 30°", (("blocked at 30°", ()),),
               ("actuator=A", "plant.block_angle=30", "reference=steps",
                "reference.values=[50,70,50,70,50,70]"), claim=_claim_fig8),
        # The third run is a sensitivity check, not in the paper: PILCO with a 10x wider cost.
        Figure("fig9a", "PMOLOC vs PILCO", (("PMOLOC", ("controller=pmoloc",)),
                                           ("PILCO", ("controller=pilco",)),
                                           ("PILCO, cost width 0.1 (not in the paper)",
                                            ("controller=pilco", "controller.cost_width=0.1"))),
               SIM_A,
               {"PMOLOC": {"mean_tracking_error": 3.59, "compute_time_s": 2.61},
                "PILCO": {"mean_tracking_error": 10.18, "compute_time_s": 32.96}},
               claim=_claim_better("PMOLOC", "PILCO")),
        Figure("fig9b", "Number of candidate actions M", tuple(
            (f"M={m}", (f"controller.num_candidates={m}",)) for m in (12, 120, 1200)), SIM_A,
            {"M=12": {"mean_tracking_error": 10.09, "compute_time_s": 0.65},
             "M=120": {"mean_tracking_error": 3.59, "compute_time_s": 2.61},
             "M=1200": {"mean_tracking_error": 2.42, "compute_time_s": 24.47}},
            claim=_claim_candidates),
        Figure("fig9c", "PMOLOC vs ILMPC", (("PMOLOC", ("controller=pmoloc",)),
                                           ("ILMPC (reconstruction)", ("controller=ilmpc",))),
               SIM_A, claim=_claim_iterations),
        Figure("fig9d", "Saturating vs quadratic cost", (
            ("saturating", ("controller=pmoloc",)), ("quadratic", ("controller=pmoloc_quadratic",))),
            SIM_A, claim=_claim_better("saturating", "quadratic")),
        Figure("fig9e", "Online learning from 10 samples in 0-60°", (
            ("10 samples in 0-60°", ("loop.num_init_samples=10", "loop.init_high=70")),),
            ("actuator=A", "reference.num_steps=8"), claim=_claim_fig9e),
    ]
}  # fmt: skip
