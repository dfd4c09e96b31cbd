"""The claims on a step's response: fig3a (settling and overshoot once tracking has
converged), fig3b (the cost width σc), fig3c (the virtual-action gain λ), fig7 (a varying
reference) and fig8 (a blocked actuator)."""

from __future__ import annotations

import math

import numpy as np

from experiments.figures.deciding import (
    SESOI,
    below_sesoi_primary,
    beside_trend,
    magnitude,
    primary,
    slope_primary,
)
from experiments.figures.protocol import FIG3A_NOISE_FREE, PAPER_SAYS
from experiments.figures.rows import per_seed, run_mean, values
from experiments.figures.types import Claim, Primary, Row, Rows, Test
from pmoloc.analysis import stats, verdicts

#: ε of every figure's runs (``loop.tolerance``, conf/config.yaml; no figure overrides it)
TOLERANCE = 0.01


def converged_step(row: Row) -> Row | None:
    """The step where tracking has converged: the first iteration, from the run's converged
    iteration on, whose relative error is below ε (Algorithm 1's "desired tracking
    performance was achieved") and whose step is defined -- a command at least 2° from where
    the actuator was (a smaller "step" has no overshoot or settling time, and it is where a
    first hit of ε is easiest). ``None`` if the run has no such step."""
    i = row.get("converged_iteration")
    if i is None:
        return None
    for step in (row.get("iterations") or [])[int(i) :]:
        over, rel = step.get("overshoot_pct"), step.get("relative_error")
        if rel is not None and rel < TOLERANCE and over is not None and math.isfinite(over):
            return step
    return None


def step_settling(step: Row, window: float) -> float:
    """A step's settling time; one that never settles counts as its whole ``window`` (a lower
    bound of the true one); NaN for a zero-size step (no overshoot either)."""
    s, over = step.get("settling_time_s"), step.get("overshoot_pct")
    if s is not None and math.isfinite(s):
        return float(s)
    return math.nan if over is None or not math.isfinite(over) else float(window)


def at_converged_step(rows: Rows, label: str) -> tuple[np.ndarray, np.ndarray, str]:
    """Overshoot (%) and settling time (s) of each seed's converged step (NaN for a seed
    without one), and a line saying how many seeds have none, and why."""
    over, settle, never, small = [], [], 0, 0
    for row in rows[label]:
        step = converged_step(row)
        if step is None:
            never += row.get("converged_iteration") is None
            small += row.get("converged_iteration") is not None
            over.append(math.nan)
            settle.append(math.nan)
        else:
            over.append(float(step["overshoot_pct"]))
            settle.append(step_settling(step, row.get("step_duration_s", math.nan)))
    n = len(rows[label])
    missing = (
        f"{label}: {never} of {n} seeds never converged and {small} converged only on "
        "steps under 2°; they have no converged step and are left out of its tests (n "
        "counts the others)"
    )
    return np.array(over), np.array(settle), missing


def _fig3a_parts(rows: Rows, label: str) -> tuple[Primary, Primary, str]:
    over, settle, missing = at_converged_step(rows, label)
    return (
        primary(
            "overshoot",
            f"{label}: overshoot at the converged step (%) − 5, < 0",
            over - 5.0,
            "less",
            magnitude(over),
        ),
        primary(
            "settling",
            f"{label}: settling time at the converged step (s) − 2, < 0 (never settled = its "
            "window)",
            settle - 2.0,
            "less",
            magnitude(settle),
        ),
        missing,
    )


def claim_fig3a(rows: Rows) -> Claim:
    """fig3a: at the converged step, settling < 2 s and overshoot < 5 % (a conjunction);
    the noise-free surrogate beside."""
    over, settle, missing = _fig3a_parts(rows, "PMOLOC")
    beside: list[Test] = [
        Test(
            "PMOLOC: converged (first iteration below ε)",
            stats.rate(values(rows, "PMOLOC", "converged")),
        )
    ]
    quiet = ""
    if FIG3A_NOISE_FREE in rows:
        q_over, q_settle, q_missing = _fig3a_parts(rows, FIG3A_NOISE_FREE)
        beside += [Test(q_over.evidence.name, q_over.evidence)]
        beside += [Test(q_settle.evidence.name, q_settle.evidence)]
        beside += [
            Test(
                f"{FIG3A_NOISE_FREE}: converged (first iteration below ε)",
                stats.rate(values(rows, FIG3A_NOISE_FREE, "converged")),
            )
        ]
        quiet = (
            " Beside it, the same runs on the noise-free surrogate (plant.sample=false: "
            "the GP's mean, without its sampled noise of a few degrees in transients); "
            f"{q_missing}."
        )
    final = values(rows, "PMOLOC", "overshoot_pct")
    beside.append(
        Test(
            "PMOLOC: overshoot of the final step, converged or not (%) − 5 (the former reading)",
            verdicts.signflip_evidence(
                "overshoot of the final step − 5", final - 5.0, "less", SESOI["overshoot"][0]
            ),
        )
    )
    return Claim(
        "once tracking has converged, the step settles fast (< 2 s) with small overshoot "
        "(< 5 %); paper: 1 s, 2.4 %.",
        (over, settle),
        tuple(beside),
        note="measured on each seed's converged step: its first iteration whose relative "
        'error is below ε (the paper\'s "when desired tracking performance was achieved") '
        "and whose command is at least 2° from where the actuator was (a smaller one has no "
        f"overshoot or settling time). {missing}. A converged step is selected by its own "
        f"small error, which also bounds its transient.{quiet}",
        paper=PAPER_SAYS["fig3a"],
        conjunction=True,
    )


def claim_sigma(rows: Rows) -> Claim:
    """fig3b: the overshoot's slope per decade of σc is positive."""
    return Claim(
        "a larger cost width σc gives more overshoot (and oscillation); 0.1 was chosen.",
        (slope_primary("overshoot", rows, "overshoot_pct", "greater", True, "overshoot (%)"),),
        (
            *beside_trend(rows, "overshoot_pct", "increasing", True, "overshoot (%)"),
            *beside_trend(
                rows, "mean_tracking_error", "increasing", True, "mean tracking error (°)"
            )[:1],
        ),
        note="slopes per seed against log10 σc.",
        paper=PAPER_SAYS["fig3b"],
    )


def claim_lambda(rows: Rows) -> Claim:
    """fig3c: λ = 0.01 has no overshoot but a larger steady-state error than λ = 0.1, and
    the overshoot grows with λ (a conjunction)."""
    lo, mid, _ = rows
    a = per_seed(rows, lo, lambda r: run_mean(r, "steady_state_error"))
    b = per_seed(rows, mid, lambda r: run_mean(r, "steady_state_error"))
    over_lo = per_seed(rows, lo, lambda r: run_mean(r, "overshoot_pct"))
    fa, fb = values(rows, lo, "final_tracking_error"), values(rows, mid, "final_tracking_error")
    return Claim(
        "λ = 0.01 has no overshoot (< 2 points) but cannot achieve the reference (a larger "
        "steady-state error than λ = 0.1), and a larger λ overshoots more.",
        (
            primary(
                "error",
                f"mean steady-state tracking error (°, last 1 s of each step), {lo} − {mid}, > 0",
                a - b,
                "greater",
                magnitude(np.r_[a, b]),
            ),
            below_sesoi_primary(
                "overshoot", f"{lo}: mean overshoot over the run's steps (%) − 2, < 0", over_lo
            ),
            slope_primary("overshoot", rows, "overshoot_pct", "greater", False, "overshoot (%)"),
        ),
        (
            Test(
                f"final tracking error (°, RMS of the last step with its transient), {lo} − {mid}"
                " (the former reading)",
                stats.paired(fa, fb, "greater"),
            ),
            *beside_trend(rows, "overshoot_pct", "increasing", False, "overshoot (%)"),
        ),
        note="a conjunction of the paper's three statements. \"Cannot achieve reference "
        'points" is a steady-state offset: the mean |r − θ| over the last second of each step '
        "(mean_steady_state_error's per-iteration values, averaged over the run), not the RMS "
        'of a step with its transient. "No overshoot" at λ = 0.01 is the run\'s mean '
        "overshoot over its steps shown below 2 points (the overshoot SESOI); the slope "
        "part is on the final step's overshoot.",
        paper=PAPER_SAYS["fig3c"],
        conjunction=True,
    )


def claim_fig7(rows: Rows) -> Claim:
    """fig7: the mean tracking error of a varying reference is below 5°."""
    err = values(rows, "C varying", "mean_tracking_error")
    return Claim(
        "satisfactory tracking of steps, sines and ramps (mean error < 5°).",
        (primary("error", "mean tracking error (°) − 5, < 0", err - 5.0, "less", magnitude(err)),),
        paper=PAPER_SAYS["fig7"],
    )


def claim_fig8(rows: Rows) -> Claim:
    """fig8: blocked at 30°, the worst relative error of the last two commands is below 5 %."""

    def worst_last_two(row: Row) -> float:
        return max(it["relative_error"] for it in row["iterations"][-2:])

    worst = per_seed(rows, "blocked at 30°", worst_last_two)
    return Claim(
        "the blocked actuator reaches both 50° and 70° (relative error < 5 % on the last two "
        "commands).",
        (
            primary(
                "relative",
                "worst relative error of the last two commands − 0.05, < 0",
                worst - 0.05,
                "less",
                magnitude(worst),
            ),
        ),
        paper=PAPER_SAYS["fig8"],
    )
