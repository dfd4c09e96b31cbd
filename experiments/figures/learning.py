"""The claims on online learning: fig5 and fig6 (every design or unit learns, against a
no-learning arm on one fixed reference) and fig9e (from 10 samples in 0-60°, the last commands
are tracked better than the first, the same targets)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from experiments.figures.deciding import SESOI, magnitude, primary
from experiments.figures.protocol import (
    FIG9E,
    FIG9E_STEPS,
    FIG9E_TARGETS,
    FIXED_NOTE,
    NO_LEARNING,
    PAPER_SAYS,
)
from experiments.figures.rows import iteration_values, per_seed, values
from experiments.figures.types import Claim, Row, Rows, Test
from pmoloc.analysis import stats, verdicts


def learning_change(row: Row, first: int, last: int) -> float:
    """A run's change in tracking error over iterations: the mean error of its last ``last``
    iterations minus that of its first ``first`` (°; < 0: it improved)."""
    e = iteration_values(row, "tracking_error")
    if e.size < max(first, last):
        return math.nan
    return float(np.mean(e[-last:]) - np.mean(e[:first]))


def learning_effect(
    rows: Rows, label: str, first: int, last: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per seed: the learning run's change over iterations, the frozen run's (the same seed,
    ``label`` + :data:`NO_LEARNING`), and the learning effect, their difference (°)."""
    frozen = label + NO_LEARNING
    learn = per_seed(rows, label, lambda r: learning_change(r, first, last))
    still = per_seed(rows, frozen, lambda r: learning_change(r, first, last))
    return learn, still, learn - still


def claim_learning(paper: str, what: str, first: int, last: int) -> Callable[[Rows], Claim]:
    """Every design/unit learns: per seed, (the error of its last iterations − its first)
    with learning minus the same without (the model frozen after the initial data), < 0,
    each one a part of a conjunction."""

    def claim(rows: Rows) -> Claim:
        labels = [label for label in rows if not label.endswith(NO_LEARNING)]
        parts, beside = [], []
        for label in labels:
            learn, still, effect = learning_effect(rows, label, first, last)
            parts.append(
                primary(
                    "error",
                    f"{label}: learning effect on the tracking error (°): (last {last} − first "
                    f"{first} iterations) with learning − without, < 0",
                    effect,
                    "less",
                    magnitude(np.r_[learn, still]),
                )
            )
            frozen = label + NO_LEARNING
            beside += [
                Test(
                    f"{label}: last {last} − first {first} iterations, tracking error (°), "
                    "with learning",
                    stats.paired(learn, np.zeros_like(learn), "less"),
                ),
                Test(
                    f"{label}: last {last} − first {first} iterations, tracking error (°), "
                    "model frozen",
                    stats.paired(still, np.zeros_like(still)),
                ),
                Test(
                    f"{label}: converged (first iteration below ε, the paper's rule)",
                    stats.rate(values(rows, label, "converged")),
                ),
                Test(
                    f"{frozen}: converged (first iteration below ε)",
                    stats.rate(values(rows, frozen, "converged")),
                ),
            ]
        return Claim(
            f"every {what} improves by online learning: its tracking error falls more over the "
            "iterations with learning than with the model frozen after the initial data.",
            tuple(parts),
            tuple(beside),
            note=f"a conjunction: every {what} must learn. All runs follow one fixed reference "
            f"(the same for every {what} and seed), {FIXED_NOTE}; the first {first} and the "
            f"last {last} iterations are the same targets in the same order. The no-learning "
            "arm is the same run (the same seed: the same initial data and plant noise) with "
            "loop.learn=false: the GP fitted on the initial data acts to the end, never "
            "refitted; the virtual action still integrates the error in both arms, so the "
            "difference is what learning adds. The paper's first-hit convergence (first "
            "iteration below ε) is reported beside, deciding nothing.",
            paper=paper,
            conjunction=True,
        )

    return claim


def claim_fig9e(rows: Rows) -> Claim:
    """fig9e: the last two commands are tracked better than the first two (the same
    targets); the learning effect against the frozen model beside."""

    def first(row: Row) -> float:
        return float(np.mean(iteration_values(row, "tracking_error")[:2]))

    def last(row: Row) -> float:
        return float(np.mean(iteration_values(row, "tracking_error")[-2:]))

    lo, fi = per_seed(rows, FIG9E, last), per_seed(rows, FIG9E, first)
    beside: list[Test] = []
    if FIG9E + NO_LEARNING in rows:
        learn, still, effect = learning_effect(rows, FIG9E, 2, 2)
        beside = [
            Test(
                "learning effect on the tracking error (°): (last 2 − first 2) with learning "
                "− without",
                verdicts.t_evidence(
                    "learning effect", effect, "less", SESOI["error"][0], magnitude(learn)
                ),
            ),
            Test(
                "last 2 − first 2 iterations, tracking error (°), model frozen",
                stats.paired(still, np.zeros_like(still)),
            ),
        ]
    return Claim(
        "poor first steps, good after online learning: the last two commands are tracked "
        "better than the first two (the same targets).",
        (
            primary(
                "error",
                "mean error of the last two − first two iterations (°), < 0",
                lo - fi,
                "less",
                magnitude(np.r_[lo, fi]),
            ),
        ),
        tuple(beside),
        note=f"on a fixed reference, {FIG9E_TARGETS[0]:g}° and {FIG9E_TARGETS[1]:g}° "
        f"alternating ({len(FIG9E_STEPS)} steps of 3 s, the paper's 24 s), both beyond the "
        "initial data's 0-60°: the first two and the last two commands are the same targets, "
        "so first-vs-last measures learning, not which commands a random reference drew "
        "first. Beside, the same runs with the model frozen after the 10 samples "
        "(loop.learn=false): what the virtual action alone achieves.",
        paper=PAPER_SAYS["fig9e"],
    )
